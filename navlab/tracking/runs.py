"""Finding the run a ``resume=`` setting points at, and what a resuming command changed."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

LAST_CHECKPOINT = Path("checkpoints") / "last.ckpt"  # navlab-pretrain's (Lightning's)
# Keys that may differ between a run and the command resuming it.
RESUME_KEYS = ("resume", "paths.output_dir")
# ... and every key under these nodes: the dashboards (logger=) may change, the training does not.
RESUME_NODES = ("logger",)
AUTO = "auto"  # resume=auto: continue this command's own run directory if it has a checkpoint


def find_resume_dir(
    resume: bool | str | None,
    task_root: str | Path,
    checkpoint: Path = LAST_CHECKPOINT,
    run_dir: str | Path | None = None,
) -> Path | None:
    """Returns the run directory to continue, or None for a new run.

    Args:
        resume: null/false for a new run; true for the newest run under ``task_root`` that has
            ``checkpoint``; ``"auto"`` for ``run_dir`` itself when it has ``checkpoint`` (a new
            run there otherwise: what a re-run sweep job wants); otherwise the path of a run
            directory.
        task_root: the directory holding this task's runs (``outputs/<task_name>``).
        checkpoint: the task's last checkpoint, relative to a run directory.
        run_dir: this command's own run directory (``resume="auto"``).

    Returns:
        The run directory, which holds ``checkpoint``.

    Raises:
        FileNotFoundError: no run (``resume=true``), or not that run, has the checkpoint.
    """
    if resume is None or resume is False:
        return None
    if resume == AUTO:
        if run_dir is None:
            raise ValueError("resume=auto: needs the command's own run directory")
        return Path(run_dir) if (Path(run_dir) / checkpoint).is_file() else None
    if resume is True:
        runs = sorted(p.parent.parent for p in Path(task_root).glob(f"*/{checkpoint}"))
        if not runs:
            raise FileNotFoundError(f"resume=true: no run under {task_root} has {checkpoint}")
        return runs[-1]
    run = Path(resume)
    if not (run / checkpoint).is_file():
        raise FileNotFoundError(f"resume={resume}: expected a run directory with {checkpoint}")
    return run


def finished_run(run_dir: str | Path, config: Mapping[str, Any]) -> dict[str, Any] | None:
    """The manifest of the finished run of ``config`` that ``run_dir`` holds (its
    ``manifest.json``), or None when it holds none.

    Raises:
        FileExistsError: it finished with other settings (the message lists them).
    """
    path = Path(run_dir) / "manifest.json"
    if not path.is_file():
        return None
    manifest = json.loads(path.read_text())
    changes = config_changes(manifest.get("config", {}), config)
    if changes:
        raise FileExistsError(
            f"{run_dir} holds a finished run with other settings: {'; '.join(changes)}; "
            "write elsewhere (hydra.run.dir=... or hydra.sweep.dir=...)"
        )
    return manifest


def _flatten(node: Any, prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}``; ``prefix`` ends in a dot below the top."""
    if isinstance(node, Mapping) and node:
        out: dict[str, Any] = {}
        for key, value in node.items():
            out.update(_flatten(value, f"{prefix}{key}."))
        return out
    return {prefix.removesuffix("."): node}


def config_changes(run: Mapping[str, Any], command: Mapping[str, Any]) -> list[str]:
    """Describes every setting (dotted key) where ``command`` differs from the ``run`` it resumes.

    Args:
        run: the run's resolved config (its ``config.yaml``), as plain containers.
        command: the resuming command's resolved config.

    Returns:
        ``"key: <run value> -> <command value>"`` lines, sorted; empty when they match apart
        from ``RESUME_KEYS`` and the keys under ``RESUME_NODES``. A key that only one side has
        matches a null on the other: a setting navlab added (or dropped) since the run, null
        when off, is no change, so a newer navlab still skips and resumes older runs.
    """
    old, new = _flatten(run), _flatten(command)
    return [
        f"{key}: {old.get(key, '<unset>')} -> {new.get(key, '<unset>')}"
        for key in sorted(old.keys() | new.keys())
        if key not in RESUME_KEYS
        and key.split(".", 1)[0] not in RESUME_NODES
        and old.get(key) != new.get(key)
    ]
