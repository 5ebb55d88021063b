"""The BEV world model's evaluation tables: per class on a held-out set (thesis Fig. 2.5) and
over temporal sequences with and without ASC/TSC (Fig. 2.6).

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
import torch.nn.functional as F
from torch import nn

from navlab.envs.pointnav.town import ROAD_CLASSES
from navlab.probes.bev_probe import (
    bev_metrics,
    class_prototypes,
    classifier_accuracy,
    nearest_prototype,
)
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


def write_report(stem: Path, result: dict[str, object], table: str) -> Path:
    """Writes ``<stem>.json`` (the result) and ``<stem>.md`` (its table) atomically; returns
    the .md path."""
    stem = Path(stem)
    atomic_write_json(stem.with_suffix(".json"), json.loads(json.dumps(result)))
    md = stem.with_suffix(".md")
    atomic_write_bytes(md, table.encode())
    return md


def _frame_scores(
    logits: torch.Tensor,  # (T, 1, S, S)
    bev: np.ndarray,  # (T, S, S)
    labels: np.ndarray,  # (T,)
    prototypes: np.ndarray,  # (K, S, S)
) -> dict[str, np.ndarray]:
    """Per-frame ACC (nearest prototype of the decoded BEV is the frame's class), MSE, CE."""
    target = torch.tensor(bev[:, None], dtype=torch.float32)
    probs = logits.sigmoid()
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    return {
        "acc": (nearest_prototype(probs.numpy(), prototypes) == labels).astype(np.float64),
        "mse": (probs - target).pow(2).flatten(1).mean(1).double().numpy(),
        "ce": ce.flatten(1).mean(1).double().numpy(),
    }


def _row(scores: dict[str, np.ndarray], labels: np.ndarray) -> dict[str, object]:
    per_class = {
        ROAD_CLASSES[c]: {k: float(v[labels == c].mean()) for k, v in scores.items()}
        | {"frames": int(np.sum(labels == c))}
        for c in np.unique(labels)
    }
    mean = {k: float(np.mean([p[k] for p in per_class.values()])) for k in scores}
    return {"per_class": per_class, "mean": mean}


def evaluate_sequences(
    encoder: nn.Module,
    decoder: nn.Module,
    train: FrameDataset,
    test: FrameDataset,
    *,
    asc: nn.Module | None = None,
    memory: nn.Module | None = None,
    rho: float = 0.8,
    confidence: str = "cosine",
    episodes: int = 5,
    min_frames: int = 30,
    corrupt: float = 0.0,
    max_frames: int = 2000,
    seed: int = 0,
) -> dict[str, object]:
    """Thesis Fig. 2.6: ACC / MSE / CE of the decoded BEV over temporal sequences, with and
    without the robustness modules.

    Each of ``episodes`` test episodes (drawn by ``seed`` among those of ``min_frames`` frames
    or more) is embedded frame by frame in order and decoded under each mode: ``perception``
    (z_t as it is), ``asc`` (its nearest anchor), ``tsc`` (eq. 2.8 with the memory model,
    fed the recorded actions) and ``asc_tsc``. ACC is whether the decoded BEV's nearest class
    prototype is the frame's road class; MSE and CE compare it with the recorded BEV.

    Args:
        encoder: float FPV images -> embeddings (B, D), frozen.
        decoder: embeddings -> BEV logits (B, 1, S, S).
        train: the training split, for the class prototypes.
        test: the split whose episodes are scored.
        asc: an ``AnchorStateCheck`` (``anchors.pt``): adds the asc rows.
        memory: an ``MDNRNN`` over this encoder's embeddings (``memory.pt``): adds the tsc rows.
        rho: TSC's confidence threshold.
        confidence: TSC's confidence, ``cosine`` or ``mse``.
        episodes: sequences to score.
        min_frames: shortest sequence considered.
        corrupt: probability that a frame is replaced by uniform noise before encoding (a
            glitching camera; the same frames in every mode), to see TSC reject them.
        max_frames: training frames the prototypes average.
        seed: fixes the episode draw, the corruption and the prototype frames.

    Returns:
        ``rows``: one per (episode, mode) with ``episode``, ``mode``, ``frames``,
        ``observation_kept`` (TSC's share of frames it kept), ``per_class`` {class: acc, mse,
        ce, frames} and ``mean`` (over the classes present); ``modes``.
    """
    from navlab.rl.robustness import TemporalStateCheck

    if not 0.0 <= corrupt <= 1.0:
        raise ValueError(f"corrupt: expected a probability in [0, 1], got {corrupt}")
    rng = np.random.default_rng(seed)
    prototypes = class_prototypes(train, _draw(train, max_frames, rng))
    starts, ends = test.episodes()
    long = np.flatnonzero(ends - starts >= min_frames)
    if len(long) == 0:
        raise ValueError(
            f"sequences.min_frames: no episode of {test.root} has {min_frames} frames "
            f"(longest: {int((ends - starts).max())})"
        )
    chosen = np.sort(rng.choice(long, size=min(episodes, len(long)), replace=False))
    modes = ["perception"] + ["asc"] * (asc is not None)
    modes += ["tsc"] * (memory is not None) + ["asc_tsc"] * (memory is not None and asc is not None)
    bev, labels_all = test.column("bev"), test.column(LABEL_COLUMN)
    actions_all = test.column("action").astype(np.float32)
    rows = []
    for e in chosen:
        s, t = int(starts[e]), int(ends[e])
        frames = test.frames(np.arange(s, t))
        glitch = rng.random(len(frames)) < corrupt
        frames[glitch] = rng.integers(0, 256, (int(glitch.sum()), *frames.shape[1:]), np.uint8)
        z = torch.from_numpy(embed_frames(encoder, frames)).float()
        # The action applied before each frame (none before the first).
        prev = torch.from_numpy(
            np.concatenate([np.zeros((1, 2), np.float32), actions_all[s : t - 1]])
        )
        labels = labels_all[s:t]
        for mode in modes:
            z_in = asc(z)[0] if mode in ("asc", "asc_tsc") else z
            kept = 1.0
            if mode in ("tsc", "asc_tsc"):
                tsc = TemporalStateCheck(
                    memory, rho=rho, confidence=confidence, snap=asc if mode == "asc_tsc" else None
                )
                out, used = [], []
                for i in range(len(z_in)):
                    z_hat, u, _ = tsc.step(z_in[i : i + 1], prev[i : i + 1])
                    out.append(z_hat)
                    used.append(bool(u[0]))
                z_in, kept = torch.cat(out), float(np.mean(used))
            with torch.no_grad():
                logits = decoder.eval()(z_in).float()
            row = _row(_frame_scores(logits, bev[s:t], labels, prototypes), labels)
            rows.append(
                {"episode": int(e), "mode": mode, "frames": t - s, "observation_kept": kept, **row}
            )
    return {"modes": modes, "corrupt": corrupt, "rows": rows}


def sequence_table(result: dict[str, object], *, title: str) -> str:
    """Fig. 2.6 as Markdown: a row per (sequence, mode), ACC per class, then mean ACC/MSE/CE."""
    present = [c for c in ROAD_CLASSES if any(c in r["per_class"] for r in result["rows"])]
    columns = ["sequence", "mode", "frames", "kept", *present, "ACC", "MSE", "CE"]
    lines = [f"### {title}", "", "| " + " | ".join(columns) + " |"]
    lines.append("|" + "|".join("---" for _ in columns) + "|")
    for r in result["rows"]:
        accs = [f"{r['per_class'][c]['acc']:.3f}" if c in r["per_class"] else "-" for c in present]
        m = r["mean"]
        lines.append(
            "| "
            + " | ".join(
                [
                    str(r["episode"]),
                    r["mode"],
                    str(r["frames"]),
                    f"{r['observation_kept']:.2f}",
                    *accs,
                    f"{m['acc']:.3f}",
                    f"{m['mse']:.4f}",
                    f"{m['ce']:.4f}",
                ]
            )
            + " |"
        )
    return "\n".join(lines) + "\n"
