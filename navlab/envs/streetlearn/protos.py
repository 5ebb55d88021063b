"""The official StreetLearn protobuf messages (proto2, package ``streetlearn``), built at runtime.

No ``protoc`` is needed: the file descriptor is written out here field by field, with the field
numbers and types of the upstream ``streetlearn.proto``, and turned into message classes in a
private descriptor pool (so it cannot clash with another copy of the same proto in the process).
"""

from __future__ import annotations

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

PACKAGE = "streetlearn"

_F = descriptor_pb2.FieldDescriptorProto
_OPTIONAL, _REPEATED = _F.LABEL_OPTIONAL, _F.LABEL_REPEATED
_DOUBLE, _INT32, _STRING, _BYTES = _F.TYPE_DOUBLE, _F.TYPE_INT32, _F.TYPE_STRING, _F.TYPE_BYTES
_MESSAGE, _ENUM = _F.TYPE_MESSAGE, _F.TYPE_ENUM

# (name, number, label, type, type name for message and enum fields)
_Field = tuple[str, int, int, int, str]

_LATLNG: list[_Field] = [
    ("lat", 1, _OPTIONAL, _DOUBLE, ""),
    ("lng", 2, _OPTIONAL, _DOUBLE, ""),
]
_PANO_NEIGHBOR: list[_Field] = [
    ("id", 1, _OPTIONAL, _STRING, ""),
    ("coords", 2, _OPTIONAL, _MESSAGE, "LatLng"),
    ("pano_date", 3, _OPTIONAL, _STRING, ""),
    ("snapped_coords", 4, _OPTIONAL, _MESSAGE, "LatLng"),
]
_PANO: list[_Field] = [
    ("id", 1, _OPTIONAL, _STRING, ""),
    ("address_language", 2, _OPTIONAL, _STRING, ""),
    ("street_name", 3, _OPTIONAL, _STRING, ""),
    ("full_address", 4, _OPTIONAL, _STRING, ""),
    ("description_language", 5, _OPTIONAL, _STRING, ""),
    ("description", 6, _OPTIONAL, _STRING, ""),
    ("region", 7, _OPTIONAL, _STRING, ""),
    ("country_code", 8, _OPTIONAL, _STRING, ""),
    ("coords", 9, _OPTIONAL, _MESSAGE, "LatLng"),
    ("alt", 10, _OPTIONAL, _DOUBLE, ""),
    ("roll_deg", 11, _OPTIONAL, _DOUBLE, ""),
    ("pitch_deg", 12, _OPTIONAL, _DOUBLE, ""),
    ("heading_deg", 13, _OPTIONAL, _DOUBLE, ""),
    ("pano_date", 14, _OPTIONAL, _STRING, ""),
    ("scene_type", 15, _OPTIONAL, _ENUM, "Pano.SceneType"),
    ("compressed_image", 16, _OPTIONAL, _BYTES, ""),
    ("neighbor", 17, _REPEATED, _MESSAGE, "PanoNeighbor"),
    ("temporal_neighbor", 18, _REPEATED, _MESSAGE, "PanoNeighbor"),
    ("snapped_coords", 19, _OPTIONAL, _MESSAGE, "LatLng"),
]
_PANO_CONNECTION: list[_Field] = [
    ("id", 1, _OPTIONAL, _STRING, ""),
    ("subgraph_size", 2, _OPTIONAL, _INT32, ""),
    ("neighbor", 3, _REPEATED, _STRING, ""),
]
_PANO_TEMPORAL_CONNECTION: list[_Field] = [
    ("id", 1, _OPTIONAL, _STRING, ""),
    ("neighbor", 3, _REPEATED, _STRING, ""),
]
_STREETLEARN_GRAPH: list[_Field] = [
    ("min_coords", 1, _OPTIONAL, _MESSAGE, "LatLng"),
    ("max_coords", 2, _OPTIONAL, _MESSAGE, "LatLng"),
    ("connection", 3, _REPEATED, _MESSAGE, "PanoConnection"),
    ("temporal_connection", 4, _REPEATED, _MESSAGE, "PanoTemporalConnection"),
    ("pano", 5, _REPEATED, _MESSAGE, "Pano"),
]

_MESSAGES: dict[str, list[_Field]] = {
    "LatLng": _LATLNG,
    "PanoNeighbor": _PANO_NEIGHBOR,
    "Pano": _PANO,
    "PanoConnection": _PANO_CONNECTION,
    "PanoTemporalConnection": _PANO_TEMPORAL_CONNECTION,
    "StreetLearnGraph": _STREETLEARN_GRAPH,
}


def _file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    fdp = descriptor_pb2.FileDescriptorProto(
        name="streetlearn/proto/streetlearn.proto", package=PACKAGE, syntax="proto2"
    )
    for message_name, fields in _MESSAGES.items():
        message = fdp.message_type.add(name=message_name)
        for name, number, label, type_, type_name in fields:
            field = message.field.add(name=name, number=number, label=label, type=type_)
            if type_name:
                field.type_name = f".{PACKAGE}.{type_name}"
        if message_name == "Pano":
            scene_type = message.enum_type.add(name="SceneType")
            scene_type.value.add(name="OUTDOOR", number=0)
            scene_type.value.add(name="INDOOR", number=1)
    return fdp


_POOL = descriptor_pool.DescriptorPool()
_POOL.Add(_file_descriptor())


def _message_class(name: str) -> type:
    return message_factory.GetMessageClass(_POOL.FindMessageTypeByName(f"{PACKAGE}.{name}"))


LatLng = _message_class("LatLng")
PanoNeighbor = _message_class("PanoNeighbor")
Pano = _message_class("Pano")
PanoConnection = _message_class("PanoConnection")
PanoTemporalConnection = _message_class("PanoTemporalConnection")
StreetLearnGraph = _message_class("StreetLearnGraph")
