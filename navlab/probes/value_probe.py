"""A linear value probe: how much of the return a frozen embedding explains, without any RL."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike
from torch import nn

from navlab.encoders import to_float_image


def _features_and_targets(x: ArrayLike, y: ArrayLike, name: str) -> tuple[np.ndarray, np.ndarray]:
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if x.ndim != 2 or y.shape != (len(x),) or len(x) == 0:
        raise ValueError(
            f"{name}_x, {name}_y: expected shapes (N, D) and (N,) with N >= 1, "
            f"got {x.shape} and {y.shape}"
        )
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError(f"{name}_x, {name}_y: expected finite values, found NaN or inf")
    return x, y


def value_probe(
    train_x: ArrayLike,
    train_y: ArrayLike,
    test_x: ArrayLike,
    test_y: ArrayLike,
    *,
    ridge: float = 1e-3,
) -> dict[str, Any]:
    """Fits a ridge regression from embeddings to values and scores it on held-out data.

    Features are centred and divided by one common scale, the root of the mean feature
    variance of the training set, and the intercept is not penalised. The fit minimises
    ``mean((y - z @ w - b) ** 2) + ridge * |w|^2`` over the scaled features ``z``, so ``ridge``
    is relative to the embedding's average variance whatever its overall scale, and the
    penalty is isotropic in the embedding's own geometry. Features are not standardised one
    by one: that inflates nearly-dead units (a ReLU active on a handful of fit frames) on
    held-out data, which made a random encoder's held-out R^2 on SpaceInvaders swing between
    0.12 and -90 across draws of 2000 fit frames. All in float64.

    Args:
        train_x: (N, D) training embeddings.
        train_y: (N,) training values (e.g. discounted returns).
        test_x: (M, D) held-out embeddings.
        test_y: (M,) held-out values, not all equal.
        ridge: the penalty, >= 0 (0 is least squares, minimum-norm where under-determined).

    Returns:
        ``r2``: 1 - SSE/SST on the held-out set (0 for predicting its mean, negative when
        worse); ``mse``: the held-out mean squared error; ``weights`` (D,) and ``bias``: the
        fit in the units of the raw embeddings, ``y ~ x @ weights + bias``.

    Raises:
        ValueError: wrong shapes, non-finite values, a negative ridge, or constant test
            values (for which R^2 is undefined).
    """
    x, y = _features_and_targets(train_x, train_y, "train")
    tx, ty = _features_and_targets(test_x, test_y, "test")
    if tx.shape[1] != x.shape[1]:
        raise ValueError(f"test_x: expected {x.shape[1]} features like train_x, got {tx.shape[1]}")
    if ridge < 0:
        raise ValueError(f"ridge: expected >= 0, got {ridge}")
    sst = float(np.sum((ty - ty.mean()) ** 2))
    if sst == 0.0:
        raise ValueError("test_y: all values are equal, so R^2 (1 - SSE/SST) is undefined")
    mean = x.mean(axis=0)
    scale = float(np.sqrt(x.var(axis=0).mean())) or 1.0
    z = (x - mean) / scale
    n = len(z)
    # lstsq rather than solve: with ridge 0 the normal equations may be singular.
    w = np.linalg.lstsq(
        z.T @ z / n + ridge * np.eye(z.shape[1]), z.T @ (y - y.mean()) / n, rcond=None
    )[0]
    weights = w / scale
    bias = float(y.mean() - mean @ weights)
    sse = float(np.sum((ty - tx @ weights - bias) ** 2))
    return {"r2": 1.0 - sse / sst, "mse": sse / len(ty), "weights": weights, "bias": bias}


def embed_frames(
    encoder: nn.Module, frames_uint8: ArrayLike, *, batch_size: int = 256
) -> np.ndarray:
    """Runs a frozen encoder over stored frames, batch by batch, in eval mode without autograd.

    The encoder's train/eval mode is restored afterwards. Batches go to the device of the
    encoder's first parameter (CPU for a parameterless one).

    Args:
        encoder: maps (B, C, H, W) float images in [0, 1] to (B, D) embeddings.
        frames_uint8: (N, C, H, W) uint8 frames, a numpy array or tensor, N >= 1.
        batch_size: frames per forward pass.

    Returns:
        (N, D) embeddings as a numpy array, in the encoder's output dtype.
    """
    frames = torch.as_tensor(np.asarray(frames_uint8))
    if frames.dtype != torch.uint8 or frames.ndim != 4 or len(frames) == 0:
        raise ValueError(
            f"frames_uint8: expected uint8 of shape (N, C, H, W) with N >= 1, "
            f"got {frames.dtype} {tuple(frames.shape)}"
        )
    if batch_size < 1:
        raise ValueError(f"batch_size: expected >= 1, got {batch_size}")
    device = next((p.device for p in encoder.parameters()), torch.device("cpu"))
    was_training = encoder.training
    encoder.eval()
    try:
        with torch.inference_mode():
            out = [
                encoder(to_float_image(frames[i : i + batch_size].to(device))).cpu()
                for i in range(0, len(frames), batch_size)
            ]
    finally:
        encoder.train(was_training)
    if out[0].ndim != 2:
        raise ValueError(f"encoder: expected (B, D) embeddings, got shape {tuple(out[0].shape)}")
    return torch.cat(out).numpy()
