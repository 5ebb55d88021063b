"""BEV probes of a frozen encoder on FPV/BEV frames: reconstruction quality and road classes.

The thesis scores its perception models per road-layout class (Figs. 2.5, 2.6): accuracy of
the class read from the reconstruction (nearest class prototype, a prototypical BEV per
class), and MSE / cross-entropy of the reconstructed BEV. The ResNet classifier baseline is
scored by its argmax class.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import ArrayLike
from torch import nn
from tqdm import tqdm

from navlab.encoders import to_float_image
from navlab.envs.pointnav.town import ROAD_CLASSES
from navlab.storage import FrameDataset

BEV_COLUMN, LABEL_COLUMN = "bev", "road_class"


def occupancy_overlap(
    logits: torch.Tensor,  # (B, C, S, S)
    target: torch.Tensor,  # (B, C, S, S)
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-frame intersection and union of the occupied cells (sigmoid > 0.5, i.e. logit > 0).

    Args:
        logits: predicted BEV logits.
        target: binary BEV (0/1, any dtype), same shape.

    Returns:
        (B,) intersections and (B,) unions, in cells.
    """
    if logits.shape != target.shape:
        raise ValueError(
            f"occupancy_overlap: logits {tuple(logits.shape)} and target {tuple(target.shape)} "
            "differ in shape"
        )
    pred, truth = logits > 0, target > 0.5
    return (pred & truth).flatten(1).sum(1), (pred | truth).flatten(1).sum(1)


def bev_iou(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Intersection over union of the occupied cells over a whole batch (1 where both are empty).

    Args:
        logits: (B, C, S, S) predicted BEV logits.
        target: (B, C, S, S) binary BEV.

    Returns:
        Scalar float tensor.
    """
    inter, union = (x.sum().double() for x in occupancy_overlap(logits, target))
    return torch.where(union > 0, inter / union.clamp(min=1), torch.ones_like(union)).float()


def _indices(dataset: FrameDataset, indices: ArrayLike | None) -> np.ndarray:
    if indices is None:
        return np.arange(len(dataset), dtype=np.int64)
    idx = np.asarray(indices)
    if idx.ndim != 1 or (idx.size and not np.issubdtype(idx.dtype, np.integer)):
        raise ValueError(f"indices: expected a 1-d integer array, got {idx.dtype} {idx.shape}")
    if idx.size and (idx.min() < 0 or idx.max() >= len(dataset)):
        raise ValueError(f"indices: expected frames of {dataset.root} in [0, {len(dataset)})")
    return idx.astype(np.int64)


@contextmanager
def _evaluating(*modules: nn.Module) -> Iterator[None]:
    """Eval mode and no gradients inside; each module's own mode is restored after."""
    modes = [m.training for m in modules]
    for m in modules:
        m.eval()
    try:
        with torch.no_grad():
            yield
    finally:
        for m, mode in zip(modules, modes, strict=True):
            m.train(mode)


def _outputs(
    encoder: nn.Module,
    head: nn.Module,
    dataset: FrameDataset,
    idx: np.ndarray,
    *,
    batch_size: int,
    frame_stack: int,
    progress: bool,
    desc: str,
) -> Iterator[tuple[slice, torch.Tensor]]:
    """Yields (slice of ``idx``, ``head(encoder(frames))`` on CPU) batch by batch, in order."""
    if batch_size < 1:
        raise ValueError(f"batch_size: expected >= 1, got {batch_size}")
    param = next(encoder.parameters(), None)
    device = param.device if param is not None else torch.device("cpu")
    starts = range(0, len(idx), batch_size)
    with _evaluating(encoder, head):
        for a in tqdm(starts, desc=desc, unit="batch", disable=not progress):
            sel = slice(a, a + batch_size)
            stacks = dataset.stacked(idx[sel], k=frame_stack)  # (b, k, C, H, W)
            frames = torch.from_numpy(stacks.reshape(len(stacks), -1, *stacks.shape[-2:]))
            yield sel, head(encoder(to_float_image(frames.to(device)))).float().cpu()


def nearest_prototype(
    probs: ArrayLike,  # (N, S, S) or (N, 1, S, S)
    prototypes: ArrayLike,  # (K, S, S)
) -> np.ndarray:
    """The class of the prototype nearest to each BEV in squared error (NaN prototypes skipped).

    Args:
        probs: BEV occupancy probabilities.
        prototypes: one mean BEV per class, a class without frames all NaN.

    Returns:
        (N,) int64 class indices.
    """
    p = np.asarray(probs, np.float64)
    protos = np.asarray(prototypes, np.float64)
    p = p.reshape(len(p), -1)
    flat = protos.reshape(len(protos), -1)
    if p.shape[1] != flat.shape[1]:
        raise ValueError(
            f"prototypes: BEVs of shape {protos.shape[1:]} do not match the predictions' "
            f"{np.asarray(probs).shape[1:]}"
        )
    usable = ~np.isnan(flat).any(axis=1)
    if not usable.any():
        raise ValueError("prototypes: every class prototype is NaN (no labelled frames)")
    dist = (p**2).sum(1)[:, None] - 2 * p @ np.nan_to_num(flat).T + (flat**2).sum(1)[None]
    dist[:, ~usable] = np.inf
    return dist.argmin(axis=1).astype(np.int64)


def class_prototypes(dataset: FrameDataset, indices: ArrayLike | None = None) -> np.ndarray:
    """The mean BEV of each road class over labelled frames (the thesis's prototypical BEVs).

    Args:
        dataset: an FPV/BEV dataset with ``bev`` and ``road_class`` columns.
        indices: the labelled frames; None: all.

    Returns:
        (len(ROAD_CLASSES), S, S) float64 in [0, 1]; a class without frames is all NaN.
    """
    idx = _indices(dataset, indices)
    bev, labels = dataset.column(BEV_COLUMN)[idx], dataset.column(LABEL_COLUMN)[idx]
    out = np.full((len(ROAD_CLASSES), *bev.shape[1:]), np.nan)
    for c in np.unique(labels):
        out[c] = bev[labels == c].mean(axis=0, dtype=np.float64)
    return out


def _per_class_accuracy(predicted: np.ndarray, labels: np.ndarray) -> dict[str, object]:
    """``per_class``: {class name: accuracy} for the classes present; ``mean``: their mean."""
    per_class = {
        ROAD_CLASSES[c]: float((predicted[labels == c] == c).mean()) for c in np.unique(labels)
    }
    mean = float(np.mean(list(per_class.values()))) if per_class else float("nan")
    return {"per_class": per_class, "mean": mean}


def prototype_accuracy(
    pred_bev_probs: ArrayLike,  # (N, S, S) or (N, 1, S, S)
    labels: ArrayLike,  # (N,)
    prototypes: ArrayLike,  # (K, S, S)
) -> dict[str, object]:
    """Classifies each reconstructed BEV by its nearest class prototype and scores it per class.

    Args:
        pred_bev_probs: reconstructed occupancy probabilities.
        labels: true road classes.
        prototypes: from :func:`class_prototypes`.

    Returns:
        ``per_class``: {ROAD_CLASSES name: accuracy} over the classes present in ``labels``;
        ``mean``: the mean of those accuracies (each class counts once).
    """
    labels = np.asarray(labels, np.int64)
    if labels.shape != (len(np.asarray(pred_bev_probs)),):
        raise ValueError("labels: expected one road class per predicted BEV")
    return _per_class_accuracy(nearest_prototype(pred_bev_probs, prototypes), labels)


def _scores(
    inter: np.ndarray, union: np.ndarray, sq_err: np.ndarray, bce: np.ndarray
) -> dict[str, float]:
    """Scores of a set of frames from their (N,) per-frame overlaps and mean errors."""
    u = float(union.sum())
    return {
        "iou": float(inter.sum()) / u if u > 0 else 1.0,
        "mse": float(sq_err.mean()),
        "ce": float(bce.mean()),
        "frames": len(inter),
    }


def bev_metrics(
    encoder: nn.Module,
    head: nn.Module,
    dataset: FrameDataset,
    indices: ArrayLike | None = None,
    *,
    batch_size: int = 256,
    frame_stack: int = 1,
    prototypes: ArrayLike | None = None,
    progress: bool = True,
) -> dict[str, object]:
    """Scores the BEVs that ``head(encoder(fpv))`` reconstructs against the recorded BEVs.

    Args:
        encoder: maps float FPV images (B, C, H, W) to embeddings (B, D).
        head: maps embeddings to BEV logits (B, 1, S, S) (a criterion's ``bev_head()``).
        dataset: an FPV/BEV dataset with ``bev`` and ``road_class`` columns.
        indices: the frames to score; None: all.
        batch_size: frames per forward pass.
        frame_stack: frames per observation, as the encoder was trained.
        prototypes: class prototypes (:func:`class_prototypes`); given, the result also holds
            ``prototype_accuracy`` as :func:`prototype_accuracy` returns it.
        progress: show a progress bar.

    Returns:
        ``iou``: intersection over union of the occupied cells (logit > 0) over all frames;
        ``mse``: mean squared error of the sigmoid; ``ce``: mean per-cell binary
        cross-entropy; ``frames``; ``per_class``: the same four per road class present,
        keyed by ROAD_CLASSES names.
    """
    idx = _indices(dataset, indices)
    bev, labels = dataset.column(BEV_COLUMN), dataset.column(LABEL_COLUMN)[idx]
    n = len(idx)
    inter, union = np.zeros(n), np.zeros(n)
    sq_err, bce = np.zeros(n), np.zeros(n)
    nearest = np.zeros(n, np.int64)
    outputs = _outputs(
        encoder,
        head,
        dataset,
        idx,
        batch_size=batch_size,
        frame_stack=frame_stack,
        progress=progress,
        desc="bev metrics",
    )
    for sel, logits in outputs:
        target = torch.from_numpy(bev[idx[sel]][:, None]).float()  # (b, 1, S, S)
        if logits.shape != target.shape:
            raise ValueError(
                f"head: expected BEV logits of shape (B, 1, {bev.shape[1]}, {bev.shape[2]}), "
                f"got {tuple(logits.shape)}"
            )
        i, u = occupancy_overlap(logits, target)
        inter[sel], union[sel] = i.numpy(), u.numpy()
        probs = logits.sigmoid()
        sq_err[sel] = (probs - target).pow(2).flatten(1).mean(1).numpy()
        ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
        bce[sel] = ce.flatten(1).mean(1).numpy()
        if prototypes is not None:
            nearest[sel] = nearest_prototype(probs.numpy(), prototypes)
    result: dict[str, object] = _scores(inter, union, sq_err, bce)
    result["per_class"] = {
        ROAD_CLASSES[c]: _scores(*(x[labels == c] for x in (inter, union, sq_err, bce)))
        for c in np.unique(labels)
    }
    if prototypes is not None:
        result["prototype_accuracy"] = _per_class_accuracy(nearest, labels)
    return result


def classifier_accuracy(
    encoder: nn.Module,
    classifier_head: nn.Module,
    dataset: FrameDataset,
    indices: ArrayLike | None = None,
    *,
    batch_size: int = 256,
    frame_stack: int = 1,
    progress: bool = True,
) -> dict[str, object]:
    """Per-class accuracy of the road class ``argmax classifier_head(encoder(fpv))``.

    Args:
        encoder: maps float FPV images (B, C, H, W) to embeddings (B, D).
        classifier_head: maps embeddings to class logits (B, len(ROAD_CLASSES)).
        dataset: an FPV/BEV dataset with a ``road_class`` column.
        indices: the frames to score; None: all.
        batch_size: frames per forward pass.
        frame_stack: frames per observation, as the encoder was trained.
        progress: show a progress bar.

    Returns:
        As :func:`prototype_accuracy`: ``per_class`` and ``mean``.
    """
    idx = _indices(dataset, indices)
    predicted = np.zeros(len(idx), np.int64)
    outputs = _outputs(
        encoder,
        classifier_head,
        dataset,
        idx,
        batch_size=batch_size,
        frame_stack=frame_stack,
        progress=progress,
        desc="classifier accuracy",
    )
    for sel, logits in outputs:
        if logits.ndim != 2 or logits.shape[1] != len(ROAD_CLASSES):
            raise ValueError(
                f"classifier_head: expected logits of shape (B, {len(ROAD_CLASSES)}), "
                f"got {tuple(logits.shape)}"
            )
        predicted[sel] = logits.argmax(1).numpy()
    return _per_class_accuracy(predicted, dataset.column(LABEL_COLUMN)[idx])
