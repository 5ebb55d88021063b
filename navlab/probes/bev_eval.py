"""The BEV perception model's per-class evaluation table (thesis Fig. 2.5) on a held-out set.

For each road-layout class: the accuracy of the encoder's class decision and, when it has a BEV
decoder, the reconstruction's IoU, MSE and cross-entropy. The class decision is the classifier
head's (the classifier baseline), the nearest class prototype of the reconstruction (the thesis
assigns each class a prototypical BEV; prototypes are the training split's mean BEV per class),
and, for every encoder, the label of the nearest ASC anchor (eq. 2.7) among labelled training
embeddings. The same table is written as JSON and Markdown.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from torch import nn

from navlab.envs.pointnav.town import ROAD_CLASSES
from navlab.probes.bev_probe import bev_metrics, class_prototypes, classifier_accuracy
from navlab.probes.value_probe import embed_frames
from navlab.storage import FrameDataset, atomic_write_bytes, atomic_write_json

LABEL_COLUMN = "road_class"


def _draw(dataset: FrameDataset, max_frames: int, rng: np.random.Generator) -> np.ndarray:
    n = len(dataset)
    if max_frames < 1:
        raise ValueError(f"max_frames: expected >= 1, got {max_frames}")
    return np.sort(rng.choice(n, size=min(n, max_frames), replace=False))


def anchor_accuracy(asc: nn.Module, z: torch.Tensor, labels: np.ndarray) -> dict[str, object]:
    """Accuracy of the nearest anchor's label per class (ASC's match, eq. 2.7).

    Args:
        asc: an ``AnchorStateCheck`` with labelled anchors.
        z: (N, D) embeddings.
        labels: (N,) their true road classes.

    Returns:
        ``per_class`` {class name: accuracy} over the classes present in ``labels`` and
        ``mean`` over those classes.
    """
    with torch.no_grad():
        _, index, _ = asc(z)
    predicted = asc.labels[index].numpy()
    per_class = {
        ROAD_CLASSES[c]: float(np.mean(predicted[labels == c] == c)) for c in np.unique(labels)
    }
    return {"per_class": per_class, "mean": float(np.mean(list(per_class.values())))}


def evaluate_bev(
    encoder: nn.Module,
    train: FrameDataset,
    test: FrameDataset,
    asc: nn.Module,
    *,
    decoder: nn.Module | None = None,
    classifier: nn.Module | None = None,
    max_frames: int = 2000,
    seed: int = 0,
    progress: bool = True,
) -> dict[str, object]:
    """The Fig. 2.5 evaluation of ``encoder`` on ``test`` with references from ``train``.

    Args:
        encoder: float FPV images (B, 3, H, W) -> embeddings (B, D), frozen.
        train: the labelled training split (the class prototypes come from it).
        test: the held-out split (another town, or a shifted set).
        asc: an ``AnchorStateCheck`` of labelled training embeddings (``build_anchors``).
        decoder: embeddings -> BEV logits (``decoder.pt``), or None.
        classifier: embeddings -> road-class logits (``classifier.pt``), or None.
        max_frames: test frames scored, and training frames the prototypes average; drawn
            uniformly by ``seed``.
        seed: fixes the draws.
        progress: show progress bars.

    Returns:
        ``frames``, ``class_frames`` {class: count}, ``anchor_accuracy``, and with a decoder
        ``reconstruction`` (iou, mse, ce, per_class) and ``prototype_accuracy``, with a
        classifier ``classifier_accuracy``; accuracies as ``{"per_class", "mean"}``.
    """
    rng = np.random.default_rng(seed)
    test_idx, train_idx = _draw(test, max_frames, rng), _draw(train, max_frames, rng)
    labels = test.column(LABEL_COLUMN)[test_idx]
    z = torch.from_numpy(embed_frames(encoder, test.frames(test_idx))).float()
    result: dict[str, object] = {
        "frames": len(test_idx),
        "class_frames": {ROAD_CLASSES[c]: int(np.sum(labels == c)) for c in np.unique(labels)},
        "anchor_accuracy": anchor_accuracy(asc, z, labels),
    }
    if decoder is not None:
        prototypes = class_prototypes(train, train_idx)
        metrics = bev_metrics(
            encoder, decoder, test, test_idx, prototypes=prototypes, progress=progress
        )
        result["prototype_accuracy"] = metrics.pop("prototype_accuracy")
        result["reconstruction"] = metrics
    if classifier is not None:
        result["classifier_accuracy"] = classifier_accuracy(
            encoder, classifier, test, test_idx, progress=progress
        )
    return result


def bev_table(result: dict[str, object], *, title: str) -> str:
    """The evaluation as a Markdown table: one row per class plus the class mean."""
    accuracies = [
        (name, result[key])
        for name, key in (
            ("classifier acc", "classifier_accuracy"),
            ("prototype acc", "prototype_accuracy"),
            ("anchor acc", "anchor_accuracy"),
        )
        if key in result
    ]
    recon = result.get("reconstruction")
    columns = ["class", "frames", *(name for name, _ in accuracies)]
    if recon:
        columns += ["IoU", "MSE", "CE"]
    lines = [f"### {title}", "", "| " + " | ".join(columns) + " |"]
    lines.append("|" + "|".join("---" for _ in columns) + "|")
    for cls, count in result["class_frames"].items():
        row = [cls, str(count), *(f"{acc['per_class'][cls]:.3f}" for _, acc in accuracies)]
        if recon:
            scores = recon["per_class"][cls]
            row += [f"{scores['iou']:.3f}", f"{scores['mse']:.4f}", f"{scores['ce']:.4f}"]
        lines.append("| " + " | ".join(row) + " |")
    row = ["mean", str(result["frames"]), *(f"{acc['mean']:.3f}" for _, acc in accuracies)]
    if recon:
        row += [f"{recon['iou']:.3f}", f"{recon['mse']:.4f}", f"{recon['ce']:.4f}"]
    lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def write_bev_report(stem: Path, result: dict[str, object], *, title: str) -> Path:
    """Writes ``<stem>.json`` and ``<stem>.md`` (the table) atomically; returns the .md path."""
    stem = Path(stem)
    atomic_write_json(stem.with_suffix(".json"), json.loads(json.dumps(result)))
    table = stem.with_suffix(".md")
    atomic_write_bytes(table, bev_table(result, title=title).encode())
    return table
