"""Encoders (nn.Modules only) and the artifacts that store them.

Image encoders take float images in [0, 1] of shape (B, C, H, W); convert stored uint8
frames with ``to_float_image`` first.
"""

from navlab.encoders.artifact import (
    ARTIFACT_FORMAT,
    ArtifactError,
    load_encoder,
    read_artifact,
    save_encoder,
)
from navlab.encoders.bev_decoder import BEVDecoder
from navlab.encoders.image import to_float_image
from navlab.encoders.mdn_rnn import MDNRNN, mixture_mean
from navlab.encoders.nature_cnn import LAYOUTS, NatureCNN
from navlab.encoders.published import CLIPResNetEncoder, R3MEncoder, ViTMAEEncoder
from navlab.encoders.resnet import ResNetEncoder

__all__ = [
    "ARTIFACT_FORMAT",
    "LAYOUTS",
    "MDNRNN",
    "ArtifactError",
    "BEVDecoder",
    "CLIPResNetEncoder",
    "NatureCNN",
    "R3MEncoder",
    "ResNetEncoder",
    "ViTMAEEncoder",
    "load_encoder",
    "mixture_mean",
    "read_artifact",
    "save_encoder",
    "to_float_image",
]
