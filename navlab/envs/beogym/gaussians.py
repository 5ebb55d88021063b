"""3D Gaussian Splatting scenes: the :class:`Gaussians` container and INRIA-layout .ply I/O.

The INRIA .ply stores raw parameters (opacity logit, log scale, unnormalised quaternion); a
:class:`Gaussians` holds them activated, so renderers never re-apply the activations.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElement

from navlab.storage.atomic import atomic_open

_MAX_SH_DEGREE = 3


@dataclass
class Gaussians:
    """A scene of N Gaussians with activated parameters.

    Attributes:
        means: [N, 3] float32 world positions.
        quats: [N, 4] float32 unit quaternions, w first.
        scales: [N, 3] float32 positive standard deviations along the local axes.
        opacities: [N] float32 in (0, 1).
        sh: [N, K, 3] float32 SH coefficients, K = (sh_degree + 1) ** 2, last axis RGB.
        sh_degree: SH degree in 0..3.
    """

    means: np.ndarray
    quats: np.ndarray
    scales: np.ndarray
    opacities: np.ndarray
    sh: np.ndarray
    sh_degree: int

    def __post_init__(self) -> None:
        n = len(self.means)
        k = (self.sh_degree + 1) ** 2
        expected = {
            "means": (n, 3),
            "quats": (n, 4),
            "scales": (n, 3),
            "opacities": (n,),
            "sh": (n, k, 3),
        }
        if not 0 <= self.sh_degree <= _MAX_SH_DEGREE:
            raise ValueError(f"Gaussians.sh_degree: expected 0..3, got {self.sh_degree}")
        for name, shape in expected.items():
            value = np.asarray(getattr(self, name), dtype=np.float32)
            if value.shape != shape:
                raise ValueError(f"Gaussians.{name}: expected shape {shape}, got {value.shape}")
            setattr(self, name, value)

    def __len__(self) -> int:
        return len(self.means)


def _property_names(sh_degree: int) -> list[str]:
    """The INRIA property order for one SH degree."""
    n_rest = 3 * ((sh_degree + 1) ** 2 - 1)
    return (
        ["x", "y", "z", "nx", "ny", "nz"]
        + [f"f_dc_{i}" for i in range(3)]
        + [f"f_rest_{i}" for i in range(n_rest)]
        + ["opacity"]
        + [f"scale_{i}" for i in range(3)]
        + [f"rot_{i}" for i in range(4)]
    )


def _sh_degree_from_rest(path: Path, names: set[str]) -> int:
    n_rest = sum(1 for name in names if name.startswith("f_rest_"))
    for degree in range(_MAX_SH_DEGREE + 1):
        if n_rest == 3 * ((degree + 1) ** 2 - 1):
            return degree
    raise ValueError(
        f"{path}: {n_rest} f_rest_* properties; expected 0, 9, 24 or 45 (SH degree 0..3)"
    )


def load_ply(path: str | Path) -> Gaussians:
    """Reads a 3D Gaussian Splatting .ply in the INRIA layout.

    Normals (nx, ny, nz) are optional since renderers ignore them; every other property of the
    layout is required.

    Args:
        path: the .ply file.

    Returns:
        The activated scene: sigmoid opacities, exp scales, normalised quaternions.

    Raises:
        ValueError: a missing element or property, an f_rest count that matches no SH degree,
            a non-finite value, or a zero quaternion; the message names the file.
    """
    path = Path(path)
    ply = PlyData.read(str(path))
    if "vertex" not in ply:
        raise ValueError(f"{path}: no 'vertex' element")
    data = ply["vertex"].data
    names = set(data.dtype.names)
    degree = _sh_degree_from_rest(path, names)
    k = (degree + 1) ** 2
    for name in _property_names(degree):
        if name not in names and name not in ("nx", "ny", "nz"):
            raise ValueError(f"{path}: missing vertex property '{name}'")

    def column(*cols: str) -> np.ndarray:
        out = np.stack([np.asarray(data[c], dtype=np.float64) for c in cols], axis=-1)
        for i, c in enumerate(cols):
            if not np.all(np.isfinite(out[:, i])):
                raise ValueError(f"{path}: vertex property '{c}' has non-finite values")
        return out

    n = len(data)
    dc = column("f_dc_0", "f_dc_1", "f_dc_2")
    rest = column(*[f"f_rest_{i}" for i in range(3 * (k - 1))]) if k > 1 else np.zeros((n, 0))
    sh = np.empty((n, k, 3))
    sh[:, 0] = dc
    # f_rest is channel-major: all k - 1 coefficients of R, then G, then B.
    sh[:, 1:] = rest.reshape(n, 3, k - 1).transpose(0, 2, 1)
    quats = column("rot_0", "rot_1", "rot_2", "rot_3")
    norms = np.linalg.norm(quats, axis=1, keepdims=True)
    if np.any(norms == 0):
        raise ValueError(f"{path}: vertex properties 'rot_0..3' hold a zero quaternion")
    logit = column("opacity")[:, 0]
    return Gaussians(
        means=column("x", "y", "z"),
        quats=quats / norms,
        scales=np.exp(column("scale_0", "scale_1", "scale_2")),
        opacities=1.0 / (1.0 + np.exp(-logit)),
        sh=sh,
        sh_degree=degree,
    )


def save_ply(path: str | Path, gaussians: Gaussians) -> None:
    """Writes ``gaussians`` as a binary INRIA-layout .ply, atomically.

    Normals are written as zeros. Activations are inverted (logit, log), so
    ``load_ply(save_ply(g))`` gives ``g`` back up to float32 rounding.

    Args:
        path: the output file.
        gaussians: the scene.
    """
    g = gaussians
    n, k = len(g), (g.sh_degree + 1) ** 2
    opac = np.clip(g.opacities.astype(np.float64), 1e-7, 1 - 1e-7)
    columns = [
        g.means,
        np.zeros((n, 3)),
        g.sh[:, 0],
        g.sh[:, 1:].transpose(0, 2, 1).reshape(n, 3 * (k - 1)),
        np.log(opac / (1 - opac))[:, None],
        np.log(g.scales),
        g.quats,
    ]
    values = np.concatenate(columns, axis=1).astype(np.float32)
    names = _property_names(g.sh_degree)
    records = np.empty(n, dtype=[(name, "f4") for name in names])
    for i, name in enumerate(names):
        records[name] = values[:, i]
    with atomic_open(path, "wb") as f:
        PlyData([PlyElement.describe(records, "vertex")]).write(f)
