"""Matplotlib figures without pyplot's global state, written atomically."""

from __future__ import annotations

from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from navlab.storage import atomic_open

FORMATS = {".png": "png", ".pdf": "pdf", ".svg": "svg"}


def new_figure(width: float, height: float, dpi: int = 100) -> Figure:
    """A figure on an Agg canvas (no display needed), ``width`` x ``height`` inches."""
    fig = Figure(figsize=(width, height), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: str | Path) -> Path:
    """Writes ``fig`` to ``path`` (.png, .pdf or .svg), so that it is the old file or the new one.

    Raises:
        ValueError: the suffix is none of those.
    """
    path = Path(path)
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise ValueError(f"{path}: expected one of the suffixes {sorted(FORMATS)}")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "wb") as f:
        fig.savefig(f, format=fmt)
    return path
