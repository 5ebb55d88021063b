"""Experiment tracking: logger construction and run manifests."""

from navlab.tracking.csv import ResumableCSVLogger
from navlab.tracking.manifest import code_version, write_run_manifest
from navlab.tracking.runs import find_resume_dir
from navlab.tracking.wandb import wandb_logger

__all__ = [
    "ResumableCSVLogger",
    "code_version",
    "find_resume_dir",
    "wandb_logger",
    "write_run_manifest",
]
