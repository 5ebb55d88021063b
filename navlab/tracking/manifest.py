"""Run manifests: what made a run's outputs (config, code version, input hashes)."""

from __future__ import annotations

import platform
import subprocess
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import navlab
from navlab.storage.atomic import atomic_write_json


def code_version() -> str:
    """Returns the git commit of the navlab checkout (``+dirty`` if modified), or the version."""
    root = Path(navlab.__file__).resolve().parent.parent
    try:
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            timeout=5,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
            timeout=5,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return navlab.__version__
    return commit + ("+dirty" if dirty else "")


def write_run_manifest(
    run_dir: str | Path,
    *,
    task: str,
    config: Mapping[str, Any],
    inputs: Mapping[str, str] | None = None,
    outputs: Mapping[str, Any] | None = None,
) -> Path:
    """Writes ``run_dir/manifest.json`` atomically.

    Args:
        run_dir: the run directory.
        task: what ran, e.g. ``pretrain``.
        config: the resolved config as plain containers.
        inputs: name -> content hash of each input (datasets, artifacts).
        outputs: name -> path or summary of each output.

    Returns:
        The manifest's path.
    """
    manifest = {
        "format": "navlab.run/1",
        "task": task,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "code_version": code_version(),
        "navlab_version": navlab.__version__,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "command": sys.argv,
        "config": dict(config),
        "inputs": dict(inputs or {}),
        "outputs": dict(outputs or {}),
    }
    path = Path(run_dir) / "manifest.json"
    atomic_write_json(path, manifest)
    return path
