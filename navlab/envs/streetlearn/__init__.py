"""StreetLearn: street-view panoramas on a navigation graph.

:func:`open_dataset` reads a dataset (today the official LevelDB layout);
:func:`write_official` writes one; :func:`render_view` renders a pinhole view of a panorama.
"""

from navlab.envs.streetlearn.geo import angle_diff_deg, bearing_deg, haversine_m
from navlab.envs.streetlearn.official import (
    DEFAULT_MIN_GRAPH_DEPTH,
    GRAPH_KEY,
    OfficialDataset,
    Pano,
    decode_image,
    encode_image,
    open_dataset,
    write_official,
)
from navlab.envs.streetlearn.view import NAVLAB_VIEW, OFFICIAL_VIEW, render_view

__all__ = [
    "DEFAULT_MIN_GRAPH_DEPTH",
    "GRAPH_KEY",
    "NAVLAB_VIEW",
    "OFFICIAL_VIEW",
    "OfficialDataset",
    "Pano",
    "angle_diff_deg",
    "bearing_deg",
    "decode_image",
    "encode_image",
    "haversine_m",
    "open_dataset",
    "render_view",
    "write_official",
]
