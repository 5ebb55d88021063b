"""Finding the run a ``resume=`` setting points at."""

from __future__ import annotations

from pathlib import Path

LAST_CHECKPOINT = Path("checkpoints") / "last.ckpt"


def find_resume_dir(resume: bool | str | None, task_root: str | Path) -> Path | None:
    """Returns the run directory to continue, or None for a new run.

    Args:
        resume: null/false for a new run; true for the newest run under ``task_root`` that has a
            last checkpoint; otherwise the path of a run directory.
        task_root: the directory holding this task's runs (``outputs/<task_name>``).

    Returns:
        The run directory, which holds ``checkpoints/last.ckpt``.
    """
    if resume is None or resume is False:
        return None
    if resume is True:
        runs = sorted(p.parent.parent for p in Path(task_root).glob(f"*/{LAST_CHECKPOINT}"))
        if not runs:
            raise FileNotFoundError(f"resume=true: no run under {task_root} has {LAST_CHECKPOINT}")
        return runs[-1]
    run = Path(resume)
    if not (run / LAST_CHECKPOINT).is_file():
        raise FileNotFoundError(f"resume={resume}: expected a run directory with {LAST_CHECKPOINT}")
    return run
