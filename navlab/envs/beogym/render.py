"""Rendering Gaussian scenes: a backend dispatcher and the slow reference rasteriser.

Conventions (as gsplat): ``viewmat`` maps world to camera in the OpenCV frame (x right, y down,
z forward); pixel (i, j) has its centre at image coordinates (j + 0.5, i + 0.5); SH colours are
evaluated at the world-frame direction from the camera centre to each Gaussian.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from navlab.envs.beogym.gaussians import Gaussians

# Real SH constants of the 3DGS reference, bands 0..3.
SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (
    1.0925484305920792,
    -1.0925484305920792,
    0.31539156525252005,
    -1.0925484305920792,
    0.5462742152960396,
)
SH_C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)

NEAR_PLANE = 0.01  # Gaussians closer than this (camera z) are culled
COV2D_BLUR = 0.3  # added to the 2D covariance diagonal: a pixel is at least ~one pixel wide
MAX_ALPHA = 0.99
MIN_ALPHA = 1.0 / 255.0
MIN_TRANSMITTANCE = 1e-4


def sh_columns(x: Any, y: Any, z: Any, degree: int) -> list:
    """The real SH basis functions at unit directions (x, y, z), one column each, in the
    coefficient order of the INRIA .ply; numpy arrays or torch tensors alike.

    Args:
        x: the directions' x components, any shape (y, z the same).
        degree: 0..3.

    Returns:
        (degree + 1) ** 2 arrays of x's shape.
    """
    cols = [x * 0 + SH_C0]
    if degree >= 1:
        cols += [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    if degree >= 2:
        xx, yy, zz = x * x, y * y, z * z
        cols += [
            SH_C2[0] * x * y,
            SH_C2[1] * y * z,
            SH_C2[2] * (2 * zz - xx - yy),
            SH_C2[3] * x * z,
            SH_C2[4] * (xx - yy),
        ]
    if degree >= 3:
        cols += [
            SH_C3[0] * y * (3 * xx - yy),
            SH_C3[1] * x * y * z,
            SH_C3[2] * y * (4 * zz - xx - yy),
            SH_C3[3] * z * (2 * zz - 3 * xx - 3 * yy),
            SH_C3[4] * x * (4 * zz - xx - yy),
            SH_C3[5] * z * (xx - yy),
            SH_C3[6] * x * (xx - 3 * yy),
        ]
    return cols


def sh_basis(dirs: np.ndarray, degree: int) -> np.ndarray:
    """The real SH basis at unit directions.

    Args:
        dirs: [N, 3] unit directions.
        degree: 0..3.

    Returns:
        [N, (degree + 1) ** 2] basis values, in the coefficient order of the INRIA .ply.
    """
    return np.stack(sh_columns(dirs[:, 0], dirs[:, 1], dirs[:, 2], degree), axis=1)


def sh_colours(gaussians: Gaussians, campos: np.ndarray) -> np.ndarray:
    """RGB colours seen from ``campos``: max(SH . basis + 0.5, 0).

    Args:
        gaussians: the scene.
        campos: [3] camera centre in world coordinates.

    Returns:
        [N, 3] float64 colours.
    """
    dirs = gaussians.means.astype(np.float64) - campos
    dirs /= np.maximum(np.linalg.norm(dirs, axis=1, keepdims=True), 1e-12)
    basis = sh_basis(dirs, gaussians.sh_degree)  # [N, K]
    return np.maximum(np.einsum("nk,nkc->nc", basis, gaussians.sh) + 0.5, 0.0)


def _rotations(quats: np.ndarray) -> np.ndarray:
    """[N, 4] unit wxyz quaternions -> [N, 3, 3] rotation matrices."""
    w, x, y, z = (quats[:, i] for i in range(4))
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def _check_camera(viewmat: np.ndarray, K: np.ndarray, width: int, height: int) -> None:
    if viewmat.shape != (4, 4):
        raise ValueError(f"render: viewmat must have shape (4, 4), got {viewmat.shape}")
    if K.shape != (3, 3):
        raise ValueError(f"render: K must have shape (3, 3), got {K.shape}")
    if width < 1 or height < 1:
        raise ValueError(f"render: width and height must be >= 1, got {width}x{height}")


def render_reference(
    gaussians: Gaussians,
    viewmat: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    *,
    background: Sequence[float] = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """Slow, float64 reference rasteriser following the 3DGS rules exactly.

    Each Gaussian's footprint is the axis-aligned square of half-width
    ceil(3 sqrt(lambda_max)) pixels around its projected mean; tile-based renderers evaluate
    whole tiles, so they may differ from this one in faint pixels just outside that square.

    Args:
        gaussians: the scene.
        viewmat: [4, 4] world-to-camera matrix, OpenCV convention.
        K: [3, 3] pinhole intrinsics.
        width: image width in pixels.
        height: image height in pixels.
        background: RGB added with weight of the remaining transmittance.

    Returns:
        [height, width, 3] float32 image.
    """
    viewmat = np.asarray(viewmat, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    _check_camera(viewmat, K, width, height)
    bg = np.asarray(background, dtype=np.float64).reshape(3)
    R, t = viewmat[:3, :3], viewmat[:3, 3]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]

    means_c = gaussians.means.astype(np.float64) @ R.T + t  # [N, 3]
    keep = means_c[:, 2] > NEAR_PLANE
    means_c = means_c[keep]
    x, y, z = means_c[:, 0], means_c[:, 1], means_c[:, 2]
    rot = _rotations(gaussians.quats[keep].astype(np.float64))
    m = rot * gaussians.scales[keep].astype(np.float64)[:, None, :]  # R S, [N, 3, 3]
    cov_c = R @ (m @ m.transpose(0, 2, 1)) @ R.T  # [N, 3, 3]

    # As gsplat: the Jacobian is taken at x/z, y/z clamped to a margin around the frustum, which
    # keeps Gaussians far outside the view from smearing across it.
    tan_x, tan_y = 0.5 * width / fx, 0.5 * height / fy
    tx = z * np.clip(x / z, -(cx / fx + 0.3 * tan_x), (width - cx) / fx + 0.3 * tan_x)
    ty = z * np.clip(y / z, -(cy / fy + 0.3 * tan_y), (height - cy) / fy + 0.3 * tan_y)
    jac = np.zeros((len(z), 2, 3))
    jac[:, 0, 0] = fx / z
    jac[:, 0, 2] = -fx * tx / z**2
    jac[:, 1, 1] = fy / z
    jac[:, 1, 2] = -fy * ty / z**2
    cov2d = jac @ cov_c @ jac.transpose(0, 2, 1) + COV2D_BLUR * np.eye(2)
    a, b, c = cov2d[:, 0, 0], cov2d[:, 0, 1], cov2d[:, 1, 1]
    det = a * c - b * b
    mid = 0.5 * (a + c)
    radius = np.ceil(3.0 * np.sqrt(mid + np.sqrt(np.maximum(mid * mid - det, 0.0))))
    u, v = fx * x / z + cx, fy * y / z + cy

    campos = -R.T @ t
    colours = sh_colours(gaussians, campos)[keep]
    opacities = gaussians.opacities[keep].astype(np.float64)

    image = np.zeros((height, width, 3))
    trans = np.ones((height, width))
    done = np.zeros((height, width), dtype=bool)
    for n in np.argsort(z, kind="stable"):
        if det[n] <= 0:
            continue
        # Pixel (i, j) is in the footprint when its centre lies within the square.
        j0, j1 = max(int(np.ceil(u[n] - radius[n] - 0.5)), 0), int(np.floor(u[n] + radius[n] - 0.5))
        i0, i1 = max(int(np.ceil(v[n] - radius[n] - 0.5)), 0), int(np.floor(v[n] + radius[n] - 0.5))
        j1, i1 = min(j1, width - 1), min(i1, height - 1)
        if j0 > j1 or i0 > i1:
            continue
        dx = np.arange(j0, j1 + 1)[None, :] + 0.5 - u[n]
        dy = np.arange(i0, i1 + 1)[:, None] + 0.5 - v[n]
        # Mahalanobis distance with the inverse 2D covariance (the "conic").
        power = -0.5 * (c[n] * dx * dx - 2 * b[n] * dx * dy + a[n] * dy * dy) / det[n]
        alpha = np.minimum(MAX_ALPHA, opacities[n] * np.exp(power))
        win = (slice(i0, i1 + 1), slice(j0, j1 + 1))
        t_win = trans[win]
        next_t = t_win * (1.0 - alpha)
        active = (~done[win]) & (alpha >= MIN_ALPHA)
        # As the 3DGS rasteriser: the Gaussian that would drop T below the threshold ends the
        # pixel without being added.
        stop = active & (next_t < MIN_TRANSMITTANCE)
        add = active & ~stop
        image[win] += np.where(add, alpha * t_win, 0.0)[..., None] * colours[n]
        trans[win] = np.where(add, next_t, t_win)
        done[win] |= stop
    return (image + trans[..., None] * bg).astype(np.float32)


Renderer = Callable[..., np.ndarray]
# backend name -> "module:function"; modules load on first use, so optional extras (gsplat on
# CUDA) only matter to the users who pick them.
BACKENDS: dict[str, str] = {
    "reference": "navlab.envs.beogym.render:render_reference",
    "cpu": "navlab.envs.beogym.render_cpu:render_cpu",
    "torch": "navlab.envs.beogym.render_torch:render_torch",
    "gsplat": "navlab.envs.beogym.render_gsplat:render_gsplat",
}


def renderer(backend: str) -> Renderer:
    """The render function of ``backend`` (one of :data:`BACKENDS`).

    Raises:
        ValueError: an unknown backend.
    """
    if backend not in BACKENDS:
        raise ValueError(f"render: unknown backend {backend!r}; known: {sorted(BACKENDS)}")
    module, name = BACKENDS[backend].split(":")
    return getattr(importlib.import_module(module), name)


def render(
    gaussians: Gaussians,
    viewmat: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    *,
    background: Sequence[float] = (0.0, 0.0, 0.0),
    backend: str = "reference",
) -> np.ndarray:
    """Renders ``gaussians`` with the named backend.

    Args:
        gaussians: the scene.
        viewmat: [4, 4] world-to-camera matrix, OpenCV convention (x right, y down, z forward).
        K: [3, 3] pinhole intrinsics.
        width: image width in pixels.
        height: image height in pixels.
        background: RGB behind the scene.
        backend: one of :data:`BACKENDS`.

    Returns:
        [height, width, 3] float32 image.

    Raises:
        ValueError: an unknown backend or a malformed camera.
    """
    return renderer(backend)(gaussians, viewmat, K, width, height, background=background)
