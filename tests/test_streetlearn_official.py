"""The official StreetLearn LevelDB reader/writer, on LevelDB bytes generated in the test."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import plyvel
import pytest

from navlab.envs.streetlearn import (
    GRAPH_KEY,
    Pano,
    encode_image,
    open_dataset,
    protos,
    write_official,
)
from navlab.envs.streetlearn.official import component_sizes

# A line a - b - c (one component of 3) and a pair d - e (a component of 2).
GRAPH = {"a": ["b"], "b": ["a", "c"], "c": ["b"], "d": ["e"], "e": ["d"]}
COORDS = {
    "a": (40.7060, -74.0090, 10.0),
    "b": (40.7062, -74.0088, 95.5),
    "c": (40.7064, -74.0086, -170.25),
    "d": (40.4406, -79.9959, 0.0),
    "e": (40.4408, -79.9957, 359.0),
}


def _rgb(h: int, w: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def _panos(fmt: str = "png") -> list[Pano]:
    return [
        Pano(pid, lat, lng, hd, compressed_image=encode_image(_rgb(8, 16, i), fmt))
        for i, (pid, (lat, lng, hd)) in enumerate(COORDS.items())
    ]


@pytest.fixture
def city(tmp_path: Path) -> Path:
    return write_official(tmp_path / "city", _panos(), GRAPH)


def _put(path: Path, key: bytes, value: bytes | None) -> None:
    db = plyvel.DB(str(path))
    try:
        if value is None:
            db.delete(key)
        else:
            db.put(key, value)
    finally:
        db.close()


# --- an independent protobuf wire-format reader, so a field-number slip in protos.py shows ---


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = result = 0
    while True:
        b = buf[i]
        i += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, i
        shift += 7


def _wire_fields(buf: bytes) -> dict[int, list[tuple[int, object]]]:
    """Field number -> [(wire type, value)]: varint int, fixed64 as a double, bytes."""
    out: dict[int, list[tuple[int, object]]] = {}
    i = 0
    while i < len(buf):
        tag, i = _varint(buf, i)
        number, wire_type = tag >> 3, tag & 7
        if wire_type == 0:
            value, i = _varint(buf, i)
        elif wire_type == 1:
            value = struct.unpack_from("<d", buf, i)[0]
            i += 8
        elif wire_type == 2:
            n, i = _varint(buf, i)
            value = buf[i : i + n]
            i += n
        else:
            raise AssertionError(f"unexpected wire type {wire_type} for field {number}")
        out.setdefault(number, []).append((wire_type, value))
    return out


def _only(fields: dict[int, list[tuple[int, object]]], number: int, wire_type: int) -> object:
    (entry,) = fields[number]
    assert entry[0] == wire_type, f"field {number} has wire type {entry[0]}, not {wire_type}"
    return entry[1]


def test_round_trip_png_fields_and_pixels(city: Path) -> None:
    with open_dataset(city, min_graph_depth=0) as ds:
        assert len(ds) == 5
        assert ds.ids() == tuple(GRAPH) == tuple(ds)
        assert "a" in ds and "zz" not in ds
        for i, (pid, (lat, lng, heading)) in enumerate(COORDS.items()):
            pano = ds[pid]
            assert (pano.id, pano.lat, pano.lng, pano.heading_deg) == (pid, lat, lng, heading)
            assert pano.neighbors == tuple(GRAPH[pid]) == ds.neighbors(pid)
            assert pano.image.dtype == np.uint8
            np.testing.assert_array_equal(pano.image, _rgb(8, 16, i))
            np.testing.assert_array_equal(ds.image(pid), _rgb(8, 16, i))


def test_jpeg_decodes_to_the_right_shape(tmp_path: Path) -> None:
    smooth = np.broadcast_to(np.linspace(0, 255, 48, dtype=np.uint8)[None, :, None], (24, 48, 3))
    pano = Pano(
        "j", 1.0, 2.0, 3.0, compressed_image=encode_image(np.ascontiguousarray(smooth), "jpeg")
    )
    path = write_official(tmp_path / "jpeg", [pano], {"j": []})
    with open_dataset(path, min_graph_depth=1) as ds:
        image = ds.image("j")
    assert image.shape == (24, 48, 3) and image.dtype == np.uint8
    # Lossy, but a smooth ramp survives JPEG within a few grey levels.
    assert np.abs(image.astype(int) - smooth).mean() < 4


def test_component_sizes_count_edges_both_ways() -> None:
    assert component_sizes(GRAPH) == {"a": 3, "b": 3, "c": 3, "d": 2, "e": 2}
    # a -> b alone joins them; c is alone.
    assert component_sizes({"a": ["b"], "b": [], "c": []}) == {"a": 2, "b": 2, "c": 1}


def test_min_graph_depth_drops_small_subgraphs(city: Path) -> None:
    with open_dataset(city, min_graph_depth=3) as ds:  # 3 >= 3 keeps a-b-c, 2 < 3 drops d-e
        assert ds.ids() == ("a", "b", "c")
        assert ds.neighbors("b") == ("a", "c")
        with pytest.raises(KeyError, match=r"'d'.*min_graph_depth=3"):
            ds["d"]
    with open_dataset(city, min_graph_depth=4) as ds:
        assert len(ds) == 0
    with open_dataset(city) as ds:  # the official default, 200, is bigger than this city
        assert len(ds) == 0


def test_dropped_pano_leaves_the_neighbour_lists(tmp_path: Path) -> None:
    line = {"a": ["b"], "b": ["a", "c"], "c": ["b"]}
    path = write_official(
        tmp_path / "line", _panos()[:3], line, subgraph_sizes={"a": 5, "b": 1, "c": 5}
    )
    with open_dataset(path, min_graph_depth=2) as ds:
        assert ds.ids() == ("a", "c")
        assert ds.neighbors("a") == () and ds["c"].neighbors == ()
    # The stored pano record still lists b: only the loaded graph forgets it.
    db = plyvel.DB(str(path))
    try:
        neighbor = _only(_wire_fields(db.get(b"a")), 17, 2)
    finally:
        db.close()
    assert _only(_wire_fields(neighbor), 1, 2) == b"b"


def test_bytes_parse_with_an_independent_decoder(city: Path) -> None:
    db = plyvel.DB(str(city))
    try:
        records = {k: v for k, v in db.iterator()}
    finally:
        db.close()
    assert set(records) == {pid.encode() for pid in COORDS} | {GRAPH_KEY}
    for i, (pid, (lat, lng, heading)) in enumerate(COORDS.items()):
        fields = _wire_fields(records[pid.encode()])
        assert _only(fields, 1, 2) == pid.encode()
        coords = _wire_fields(_only(fields, 9, 2))
        assert (_only(coords, 1, 1), _only(coords, 2, 1)) == (lat, lng)
        assert _only(fields, 13, 1) == heading  # proto2: a set 0.0 is written too
        assert _only(fields, 16, 2) == _panos()[i].compressed_image
        neighbor_ids = [_only(_wire_fields(v), 1, 2) for _, v in fields[17]]
        assert neighbor_ids == [n.encode() for n in GRAPH[pid]]
    graph = _wire_fields(records[GRAPH_KEY])
    connections = [_wire_fields(v) for _, v in graph[3]]
    assert [_only(c, 1, 2) for c in connections] == [pid.encode() for pid in GRAPH]
    assert [_only(c, 2, 0) for c in connections] == [3, 3, 3, 2, 2]
    assert [[v for _, v in c.get(3, [])] for c in connections] == [
        [n.encode() for n in nbrs] for nbrs in GRAPH.values()
    ]
    min_coords = _wire_fields(_only(graph, 1, 2))
    assert _only(min_coords, 1, 1) == min(c[0] for c in COORDS.values())
    assert _only(min_coords, 2, 1) == min(c[1] for c in COORDS.values())
    graph_panos = [_wire_fields(v) for _, v in graph[5]]
    assert [_only(p, 1, 2) for p in graph_panos] == [pid.encode() for pid in COORDS]
    assert all(16 not in p for p in graph_panos)  # the graph's copies carry no image


def test_no_leveldb_at_path(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="missing"):
        open_dataset(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="empty"):
        open_dataset(tmp_path / "empty")


def test_missing_or_corrupt_graph_key(city: Path) -> None:
    _put(city, GRAPH_KEY, b"\xff\xff\xff")
    with pytest.raises(ValueError, match=r"'panos_connectivity' is not a serialized"):
        open_dataset(city)
    _put(city, GRAPH_KEY, None)
    with pytest.raises(ValueError, match=rf"{city}: no 'panos_connectivity' key"):
        open_dataset(city)


def test_unknown_pano_id(city: Path) -> None:
    with open_dataset(city, min_graph_depth=0) as ds:
        with pytest.raises(KeyError, match="'nope'"):
            ds["nope"]
        with pytest.raises(KeyError, match="'nope'"):
            ds.neighbors("nope")


def test_undecodable_image_names_the_pano(city: Path) -> None:
    bad = protos.Pano(id="b", compressed_image=b"not an image")
    _put(city, b"b", bad.SerializeToString())
    with open_dataset(city, min_graph_depth=0) as ds:
        pano = ds["b"]  # metadata reads; the image is decoded only on use
        with pytest.raises(ValueError, match=r"pano 'b': compressed_image is not a decodable"):
            _ = pano.image
        with pytest.raises(ValueError, match="pano 'b'"):
            ds.image("b")


def test_record_under_the_wrong_key(city: Path) -> None:
    _put(city, b"a", protos.Pano(id="zz").SerializeToString())
    with open_dataset(city, min_graph_depth=0) as ds, pytest.raises(ValueError, match="'zz'"):
        ds["a"]


def test_connection_naming_a_pano_not_in_the_db(city: Path) -> None:
    _put(city, b"e", None)  # d's connection lists e (and e's own connection is e)
    with pytest.raises(ValueError, match=r"graph connection 'd' names pano 'e'"):
        open_dataset(city, min_graph_depth=0)
    # Connections that the min_graph_depth rule drops are not checked, like upstream.
    with open_dataset(city, min_graph_depth=3) as ds:
        assert ds.ids() == ("a", "b", "c")


def test_close_releases_the_leveldb(city: Path) -> None:
    # LevelDB locks its directory: a second open in the same process fails clearly.
    with (
        open_dataset(city, min_graph_depth=0),
        pytest.raises(ValueError, match="cannot open the LevelDB"),
    ):
        open_dataset(city)
    with open_dataset(city, min_graph_depth=0) as ds:
        assert len(ds) == 5


def test_write_official_refuses_bad_input(tmp_path: Path, city: Path) -> None:
    with pytest.raises(FileExistsError, match="city"):
        write_official(city, _panos(), GRAPH)
    with pytest.raises(ValueError, match=r"graph connection 'a' names pano 'x'"):
        write_official(tmp_path / "bad", _panos(), {"a": ["x"]})
    with pytest.raises(ValueError, match="'a' is given twice"):
        write_official(tmp_path / "bad", _panos() + _panos()[:1], {})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["city"]  # no half dataset left
