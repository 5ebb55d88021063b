"""Dataset formats: sharded uint8 frames (.npy) with per-frame columns and a manifest."""

from navlab.storage.atomic import (
    atomic_open,
    atomic_write_bytes,
    atomic_write_json,
    remove_stale_tmp,
    sha256_file,
)
from navlab.storage.dataset import FrameDataset
from navlab.storage.manifest import FORMAT, MANIFEST_NAME, VERSION, DatasetError, load_manifest
from navlab.storage.writer import ShardWriter

__all__ = [
    "FORMAT",
    "MANIFEST_NAME",
    "VERSION",
    "DatasetError",
    "FrameDataset",
    "ShardWriter",
    "atomic_open",
    "atomic_write_bytes",
    "atomic_write_json",
    "load_manifest",
    "remove_stale_tmp",
    "sha256_file",
]
