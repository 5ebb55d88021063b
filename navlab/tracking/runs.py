"""Finding the run a ``resume=`` setting points at, and what a resuming command changed."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

LAST_CHECKPOINT = Path("checkpoints") / "last.ckpt"  # navlab-pretrain's (Lightning's)
# Keys that may differ between a run and the command resuming it.
RESUME_KEYS = ("resume", "paths.output_dir")


def find_resume_dir(
    resume: bool | str | None, task_root: str | Path, checkpoint: Path = LAST_CHECKPOINT
) -> Path | None:
    """Returns the run directory to continue, or None for a new run.

    Args:
        resume: null/false for a new run; true for the newest run under ``task_root`` that has
            ``checkpoint``; otherwise the path of a run directory.
        task_root: the directory holding this task's runs (``outputs/<task_name>``).
        checkpoint: the task's last checkpoint, relative to a run directory.

    Returns:
        The run directory, which holds ``checkpoint``.

    Raises:
        FileNotFoundError: no run (``resume=true``), or not that run, has the checkpoint.
    """
    if resume is None or resume is False:
        return None
    if resume is True:
        runs = sorted(p.parent.parent for p in Path(task_root).glob(f"*/{checkpoint}"))
        if not runs:
            raise FileNotFoundError(f"resume=true: no run under {task_root} has {checkpoint}")
        return runs[-1]
    run = Path(resume)
    if not (run / checkpoint).is_file():
        raise FileNotFoundError(f"resume={resume}: expected a run directory with {checkpoint}")
    return run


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
        from ``RESUME_KEYS``.
    """
    old, new = _flatten(run), _flatten(command)
    missing = object()
    return [
        f"{key}: {old.get(key, '<unset>')} -> {new.get(key, '<unset>')}"
        for key in sorted(old.keys() | new.keys())
        if key not in RESUME_KEYS and old.get(key, missing) != new.get(key, missing)
    ]
