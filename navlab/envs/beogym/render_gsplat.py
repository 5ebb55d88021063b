"""The ``"gsplat"`` backend: gsplat's CUDA rasteriser (the optional extra ``.[gsplat]``).

gsplat follows the same 3DGS rules as :func:`navlab.envs.beogym.render.render_reference`
(tile-based, so faint pixels just outside a footprint's square may differ); only its
``rasterization`` call lives here.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch

from navlab.envs.beogym.gaussians import Gaussians
from navlab.envs.beogym.render import COV2D_BLUR, NEAR_PLANE, _check_camera
from navlab.envs.beogym.render_torch import gaussians_to_torch


def _rasterization() -> Callable:
    """gsplat.rasterization, or a one-line ImportError when gsplat or CUDA is missing."""
    if not torch.cuda.is_available():
        raise ImportError("render backend 'gsplat': needs a CUDA device (and pip install gsplat)")
    try:
        from gsplat import rasterization
    except ImportError:
        raise ImportError(
            "render backend 'gsplat': gsplat is not installed (pip install gsplat)"
        ) from None
    return rasterization


def render_gsplat_params(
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
) -> torch.Tensor:
    """:func:`navlab.envs.beogym.render_torch.render_torch_params` on gsplat (CUDA tensors).

    Returns:
        [height, width, 3] image, differentiable w.r.t. the parameter tensors.

    Raises:
        ImportError: gsplat or CUDA is missing.
    """
    rasterization = _rasterization()
    dtype, device = means.dtype, means.device
    viewmat = torch.as_tensor(viewmat, dtype=dtype, device=device)
    K = torch.as_tensor(K, dtype=dtype, device=device)
    _check_camera(viewmat, K, width, height)
    bg = torch.as_tensor(background, dtype=dtype, device=device).reshape(1, 3)
    colours, _, _ = rasterization(
        means,
        quats,
        scales,
        opacities,
        sh,
        viewmat[None],
        K[None],
        width,
        height,
        near_plane=NEAR_PLANE,
        eps2d=COV2D_BLUR,
        sh_degree=sh_degree,
        backgrounds=bg,
        rasterize_mode="classic",
    )
    return colours[0]


def render_gsplat(
    gaussians: Gaussians,
    viewmat: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    *,
    background: Sequence[float] = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """The ``"gsplat"`` backend: [height, width, 3] float32 image, rendered on ``cuda``.

    Raises:
        ImportError: gsplat or CUDA is missing.
    """
    _rasterization()
    params = gaussians_to_torch(gaussians, "cuda")
    with torch.no_grad():
        image = render_gsplat_params(
            **params,
            sh_degree=gaussians.sh_degree,
            viewmat=np.asarray(viewmat, dtype=np.float32),
            K=np.asarray(K, dtype=np.float32),
            width=width,
            height=height,
            background=background,
        )
    return image.cpu().numpy()
