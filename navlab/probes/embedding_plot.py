"""A 2-D PCA picture of an embedding, coloured by value: does value vary smoothly in it?"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from navlab.figures.canvas import new_figure, save_figure


def pca(x: ArrayLike, k: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Principal components by SVD of the centred data, in float64.

    Each component's sign is fixed so that its largest-magnitude entry is positive, which
    makes the result independent of the SVD routine's sign choice.

    Args:
        x: (N, D) data, N >= 2.
        k: number of components, 1 <= k <= min(N, D).

    Returns:
        ``scores`` (N, k): the centred data projected on the components; ``components``
        (k, D): orthonormal directions, by decreasing variance; ``explained`` (k,): the
        fraction of the total variance along each (0 where the data has none).
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or len(x) < 2 or not 1 <= k <= min(x.shape):
        raise ValueError(
            f"pca: expected (N, D) data with N >= 2 and 1 <= k <= min(N, D), "
            f"got shape {x.shape} and k={k}"
        )
    if not np.isfinite(x).all():
        raise ValueError("pca: expected finite values, found NaN or inf")
    centred = x - x.mean(axis=0)
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    components = vt[:k]
    signs = np.sign(components[np.arange(k), np.abs(components).argmax(axis=1)])
    components = components * signs[:, None]
    variance = s**2
    total = variance.sum()
    explained = variance[:k] / total if total > 0 else np.zeros(k)
    return centred @ components.T, components, explained


def plot_embedding_pca(
    embeddings: ArrayLike, values: ArrayLike, path: str | Path, *, title: str = ""
) -> Path:
    """Scatters the embeddings' first two principal components, coloured by value.

    Rendered with matplotlib's Agg canvas (no display, no global pyplot state) and written
    atomically, so ``path`` is either the old file or the whole new PNG.

    Args:
        embeddings: (N, D) embeddings, N >= 2, D >= 2.
        values: (N,) the value (e.g. discounted return) of each embedding.
        path: where to write the PNG (``.png``); its directory is created.
        title: the figure's title.

    Returns:
        ``path`` as a Path.
    """
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"{path}: expected a .png path")
    values = np.asarray(values, dtype=np.float64)
    scores, _, explained = pca(embeddings, k=2)
    if values.shape != (len(scores),):
        raise ValueError(f"values: expected shape ({len(scores)},), got {values.shape}")
    fig = new_figure(5.0, 4.0)
    ax = fig.add_subplot()
    points = ax.scatter(scores[:, 0], scores[:, 1], c=values, cmap="viridis", s=6)
    fig.colorbar(points, ax=ax, label="value")
    ax.set_xlabel(f"PC 1 ({100 * explained[0]:.1f}% of variance)")
    ax.set_ylabel(f"PC 2 ({100 * explained[1]:.1f}% of variance)")
    if title:
        ax.set_title(title)
    return save_figure(fig, path)
