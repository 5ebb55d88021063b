"""A differentiable pure-torch Gaussian rasteriser (the ``"torch"`` backend).

It follows :func:`navlab.envs.beogym.render.render_reference`'s rules (EWA projection with the
frustum-clamped Jacobian, +0.3 blur, the 3-sigma square footprint, ``alpha = min(0.99, o
exp(power))``, SH at the view direction, OpenCV ``viewmat``, pixel centres at +0.5), with the
two hard rules applied as masks: an alpha below 1/255 is zeroed, and a pixel stops at the
Gaussian that would take its transmittance below 1e-4 (that one and every later one add
nothing). The masks carry no gradient, as in the 3DGS rasteriser.

Compositing is naive: the Gaussians whose footprint meets the image are sorted by depth and
evaluated over the whole image, front to back, in chunks of ``chunk_elements / (H W)`` Gaussians
with the transmittance carried from chunk to chunk, so no N x H x W tensor exists at once. With
gradients on, each chunk is recomputed during the backward pass (activation checkpointing) so
that the backward pass keeps only the carried transmittance per chunk.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch.utils.checkpoint import checkpoint

from navlab.envs.beogym.gaussians import Gaussians
from navlab.envs.beogym.render import (
    COV2D_BLUR,
    MAX_ALPHA,
    MIN_ALPHA,
    MIN_TRANSMITTANCE,
    NEAR_PLANE,
    _check_camera,
    sh_columns,
)

CHUNK_ELEMENTS = 1 << 19  # Gaussians x pixels at once: 2 MB float32 buffers (faster than 8 MB)


def sh_basis_torch(dirs: torch.Tensor, degree: int) -> torch.Tensor:
    """The real SH basis at unit directions, differentiable (torch twin of ``sh_basis``).

    Args:
        dirs: [N, 3] unit directions.
        degree: 0..3.

    Returns:
        [N, (degree + 1) ** 2] basis values, in the coefficient order of the INRIA .ply.
    """
    return torch.stack(sh_columns(*dirs.unbind(-1), degree), dim=-1)


def _rotations(quats: torch.Tensor) -> torch.Tensor:
    """[N, 4] wxyz quaternions (any length) -> [N, 3, 3] rotation matrices."""
    w, x, y, z = torch.nn.functional.normalize(quats, dim=-1).unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(-1, 3, 3)


def _project(
    means: torch.Tensor,  # [N, 3]
    quats: torch.Tensor,  # [N, 4]
    scales: torch.Tensor,  # [N, 3]
    viewmat: torch.Tensor,  # [4, 4]
    K: torch.Tensor,  # [3, 3]
    width: int,
    height: int,
) -> tuple[torch.Tensor, ...]:
    """EWA projection: depths [N], pixel means [N, 2], 2D covariances as (a, b, c) [N, 3]."""
    R, t = viewmat[:3, :3], viewmat[:3, 3]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    means_c = means @ R.T + t
    x, y, z = means_c.unbind(-1)
    m = _rotations(quats) * scales[:, None, :]  # R S
    cov_c = R @ (m @ m.transpose(1, 2)) @ R.T
    # As the reference: the Jacobian at x/z, y/z clamped to a margin around the frustum.
    tan_x, tan_y = 0.5 * width / fx, 0.5 * height / fy
    tx = z * torch.clamp(x / z, -(cx / fx + 0.3 * tan_x), (width - cx) / fx + 0.3 * tan_x)
    ty = z * torch.clamp(y / z, -(cy / fy + 0.3 * tan_y), (height - cy) / fy + 0.3 * tan_y)
    zeros = torch.zeros_like(z)
    jac = torch.stack(
        [fx / z, zeros, -fx * tx / z**2, zeros, fy / z, -fy * ty / z**2], dim=-1
    ).reshape(-1, 2, 3)
    cov2d = jac @ cov_c @ jac.transpose(1, 2)
    abc = torch.stack(
        [cov2d[:, 0, 0] + COV2D_BLUR, cov2d[:, 0, 1], cov2d[:, 1, 1] + COV2D_BLUR], dim=-1
    )
    uv = torch.stack([fx * x / z + cx, fy * y / z + cy], dim=-1)
    return z, uv, abc


@torch.no_grad()
def _footprint_radius(abc: torch.Tensor) -> torch.Tensor:
    """[N] ceil(3 sqrt(lambda_max)) of the 2D covariances, in pixels."""
    a, b, c = abc.unbind(-1)
    mid = 0.5 * (a + c)
    det = a * c - b * b
    return torch.ceil(3.0 * torch.sqrt(mid + torch.sqrt(torch.clamp_min(mid * mid - det, 0.0))))


def _composite_chunk(
    trans: torch.Tensor,  # [H, W] transmittance of the Gaussians added so far
    trans_raw: torch.Tensor,  # [H, W] transmittance of every alpha so far (the stop rule's)
    uv: torch.Tensor,  # [C, 2]
    abc: torch.Tensor,  # [C, 3]
    radius: torch.Tensor,  # [C]
    opacities: torch.Tensor,  # [C]
    colours: torch.Tensor,  # [C, 3]
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Adds C depth-sorted Gaussians behind the pixels' current state.

    Returns:
        The chunk's colour contribution [H, W, 3], the new ``trans`` and ``trans_raw``.
    """
    height, width = trans.shape
    cols = torch.arange(width, dtype=uv.dtype, device=uv.device) + 0.5
    rows = torch.arange(height, dtype=uv.dtype, device=uv.device) + 0.5
    dx = cols[None, :] - uv[:, :1]  # [C, W]
    dy = rows[None, :] - uv[:, 1:]  # [C, H]
    a, b, c = (v[:, None, None] for v in abc.unbind(-1))
    det = a * c - b * b
    dxx, dyy = dx[:, None, :], dy[:, :, None]
    power = -0.5 * (c * dxx * dxx - 2 * b * dxx * dyy + a * dyy * dyy) / det  # [C, H, W]
    alpha = torch.clamp_max(opacities[:, None, None] * torch.exp(power), MAX_ALPHA)
    with torch.no_grad():
        r = radius[:, None]
        # A pixel is in the footprint when its centre lies within the square.
        inside = (dy.abs() <= r)[:, :, None] & (dx.abs() <= r)[:, None, :]
        live = inside & (alpha >= MIN_ALPHA)
    alpha = torch.where(live, alpha, torch.zeros_like(alpha))
    with torch.no_grad():
        after_raw = trans_raw * torch.cumprod(1.0 - alpha, dim=0)
        # The Gaussian that would take T below the threshold ends the pixel unadded; T only
        # falls, so every later Gaussian of the pixel fails the same test.
        add = after_raw >= MIN_TRANSMITTANCE
    alpha = torch.where(add, alpha, torch.zeros_like(alpha))
    after = trans * torch.cumprod(1.0 - alpha, dim=0)  # [C, H, W]
    before = torch.cat([trans[None], after[:-1]], dim=0)
    image = torch.einsum("chw,cd->hwd", alpha * before, colours)
    return image, after[-1], after_raw[-1]


def render_torch_params(
    means: torch.Tensor,  # [N, 3]
    quats: torch.Tensor,  # [N, 4]
    scales: torch.Tensor,  # [N, 3]
    opacities: torch.Tensor,  # [N]
    sh: torch.Tensor,  # [N, K, 3]
    sh_degree: int,
    viewmat: torch.Tensor | np.ndarray,  # [4, 4]
    K: torch.Tensor | np.ndarray,  # [3, 3]
    width: int,
    height: int,
    background: Sequence[float] | torch.Tensor = (0.0, 0.0, 0.0),
    *,
    chunk_elements: int = CHUNK_ELEMENTS,
) -> torch.Tensor:
    """Renders Gaussians given as tensors, differentiably w.r.t. every one of them.

    Parameters are *activated*, as in :class:`~navlab.envs.beogym.gaussians.Gaussians`
    (positive scales, opacities in (0, 1)), except that quaternions may have any non-zero length
    (they are normalised here). An optimiser over raw parameters passes ``exp(log_scales)`` and
    ``sigmoid(logits)``.

    Args:
        means: world positions.
        quats: wxyz quaternions.
        scales: standard deviations along the local axes.
        opacities: opacities.
        sh: SH coefficients, K = (sh_degree + 1) ** 2, last axis RGB.
        sh_degree: 0..3.
        viewmat: world-to-camera matrix, OpenCV convention.
        K: pinhole intrinsics.
        width: image width in pixels.
        height: image height in pixels.
        background: RGB behind the scene.
        chunk_elements: Gaussians x pixels evaluated at once (memory bound).

    Returns:
        [height, width, 3] image in the parameters' dtype and device.
    """
    dtype, device = means.dtype, means.device
    viewmat = torch.as_tensor(viewmat, dtype=dtype, device=device)
    K = torch.as_tensor(K, dtype=dtype, device=device)
    _check_camera(viewmat, K, width, height)
    bg = torch.as_tensor(background, dtype=dtype, device=device).reshape(3)

    with torch.no_grad():
        z = means @ viewmat[2, :3] + viewmat[2, 3]
        front = torch.nonzero(z > NEAR_PLANE).squeeze(1)
    depth, uv, abc = _project(means[front], quats[front], scales[front], viewmat, K, width, height)
    radius = _footprint_radius(abc)
    with torch.no_grad():
        a, b, c = abc.unbind(-1)
        u, v = uv.unbind(-1)
        # The square's pixel span [ceil(u - r - 0.5), floor(u + r - 0.5)] must meet the image.
        meets = (
            (a * c - b * b > 0)
            & (torch.ceil(u - radius - 0.5) <= width - 1)
            & (torch.floor(u + radius - 0.5) >= 0)
            & (torch.ceil(v - radius - 0.5) <= height - 1)
            & (torch.floor(v + radius - 0.5) >= 0)
        )
        keep = torch.nonzero(meets).squeeze(1)
        keep = keep[torch.argsort(depth[keep], stable=True)]
    idx = front[keep]
    R, t = viewmat[:3, :3], viewmat[:3, 3]
    dirs = torch.nn.functional.normalize(means[idx] - (-R.T @ t), dim=-1, eps=1e-12)
    basis = sh_basis_torch(dirs, sh_degree)  # [M, K]
    colours = torch.clamp_min(torch.einsum("nk,nkc->nc", basis, sh[idx]) + 0.5, 0.0)
    uv, abc, radius, opac = uv[keep], abc[keep], radius[keep], opacities[idx]

    image = torch.zeros((height, width, 3), dtype=dtype, device=device)
    trans = torch.ones((height, width), dtype=dtype, device=device)
    trans_raw = torch.ones((height, width), dtype=dtype, device=device)
    step = max(1, chunk_elements // (width * height))
    grad = torch.is_grad_enabled()
    for s in range(0, len(idx), step):
        chunk = (trans, trans_raw, uv[s : s + step], abc[s : s + step], radius[s : s + step])
        chunk += (opac[s : s + step], colours[s : s + step])
        if grad:
            part, trans, trans_raw = checkpoint(_composite_chunk, *chunk, use_reentrant=False)
        else:
            part, trans, trans_raw = _composite_chunk(*chunk)
        image = image + part
        if not bool((trans_raw >= MIN_TRANSMITTANCE).any()):
            break
    return image + trans[..., None] * bg


def gaussians_to_torch(
    gaussians: Gaussians, device: str | torch.device = "cpu"
) -> dict[str, torch.Tensor]:
    """The scene's arrays as float32 tensors, keyed as :func:`render_torch_params`'s arguments."""
    names = ("means", "quats", "scales", "opacities", "sh")
    return {n: torch.as_tensor(getattr(gaussians, n), device=device) for n in names}


def render_torch(
    gaussians: Gaussians,
    viewmat: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    *,
    background: Sequence[float] = (0.0, 0.0, 0.0),
    device: str | torch.device = "cpu",
) -> np.ndarray:
    """The ``"torch"`` backend: :func:`render_torch_params` in float32, without gradients.

    Args:
        gaussians: the scene.
        viewmat: [4, 4] world-to-camera matrix, OpenCV convention.
        K: [3, 3] pinhole intrinsics.
        width: image width in pixels.
        height: image height in pixels.
        background: RGB behind the scene.
        device: where to render.

    Returns:
        [height, width, 3] float32 image.
    """
    params = gaussians_to_torch(gaussians, device)
    with torch.no_grad():
        image = render_torch_params(
            **params,
            sh_degree=gaussians.sh_degree,
            viewmat=np.asarray(viewmat, dtype=np.float32),
            K=np.asarray(K, dtype=np.float32),
            width=width,
            height=height,
            background=background,
        )
    return image.cpu().numpy()
