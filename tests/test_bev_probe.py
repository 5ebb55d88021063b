"""BEV probes: reconstruction metrics, class prototypes and per-class accuracies."""

import math

import numpy as np
import pytest
import torch
from torch import nn

from navlab.envs.pointnav.dataset import record_fpv_bev
from navlab.envs.pointnav.town import ROAD_CLASSES
from navlab.probes.bev_probe import (
    bev_iou,
    bev_metrics,
    class_prototypes,
    classifier_accuracy,
    nearest_prototype,
    prototype_accuracy,
)
from navlab.storage import FrameDataset

BIG = 30.0


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    root = tmp_path_factory.mktemp("fpv_bev") / "val"
    record_fpv_bev(
        root,
        num_frames=240,
        town_seeds=[0, 1],
        fpv_size=16,
        bev_size=16,
        town_kwargs={"size": [3, 3], "tile_m": 12.0},
        episode_s=3.0,
        progress=False,
    )
    return FrameDataset(root)


class Lookup(nn.Module):
    """Finds each input frame in the dataset's frames and answers from a per-frame table.

    With the flattening encoder below, head(encoder(fpv)) is any chosen function of the frame.
    """

    def __init__(self, ds, answers: torch.Tensor) -> None:
        super().__init__()
        frames = torch.from_numpy(ds.frames(np.arange(len(ds))))
        self.register_buffer("keys", frames.flatten(1).float() / 255)
        self.register_buffer("answers", answers)

    def forward(self, z):
        return self.answers[torch.cdist(z, self.keys).argmin(1)]


def flat_encoder():
    return nn.Flatten()


def bev_logits(ds, sign=1.0):
    bev = torch.from_numpy(ds.column("bev")[:, None].astype(np.float32))
    return sign * BIG * (2 * bev - 1)


def test_a_perfect_head_scores_iou_one_and_no_error(ds):
    m = bev_metrics(flat_encoder(), Lookup(ds, bev_logits(ds)), ds, batch_size=50, progress=False)
    assert m["iou"] == 1.0 and m["frames"] == len(ds)
    assert m["mse"] < 1e-20 and m["ce"] == pytest.approx(math.log1p(math.exp(-BIG)), rel=1e-3)
    labels = ds.column("road_class")
    present = {ROAD_CLASSES[c]: int(n) for c, n in enumerate(np.bincount(labels)) if n}
    assert {k: v["frames"] for k, v in m["per_class"].items()} == present
    assert all(v["iou"] == 1.0 for v in m["per_class"].values())
    wrong = bev_metrics(flat_encoder(), Lookup(ds, bev_logits(ds, -1)), ds, progress=False)
    assert wrong["iou"] == 0.0 and wrong["mse"] == pytest.approx(1.0)
    assert wrong["ce"] == pytest.approx(BIG, rel=1e-6)


def test_constant_heads_match_hand_values_per_class(ds):
    bev = ds.column("bev").astype(np.float64)
    labels = ds.column("road_class")
    idx = np.arange(3, len(ds), 2)
    zero = Lookup(ds, torch.zeros(len(ds), 1, 16, 16))
    m = bev_metrics(flat_encoder(), zero, ds, idx, batch_size=32, progress=False)
    # sigmoid(0) = 0.5 everywhere: nothing predicted occupied, error 1/4, BCE log 2.
    assert (
        m["iou"] == 0.0
        and m["mse"] == pytest.approx(0.25)
        and m["ce"] == pytest.approx(math.log(2))
    )
    assert m["frames"] == len(idx)
    full = Lookup(ds, torch.full((len(ds), 1, 16, 16), BIG))
    m = bev_metrics(flat_encoder(), full, ds, idx, batch_size=17, progress=False)
    for name, scores in m["per_class"].items():
        sel = idx[labels[idx] == ROAD_CLASSES.index(name)]
        # All cells predicted occupied: IoU = occupied share, squared error = free share.
        assert scores["iou"] == pytest.approx(bev[sel].mean())
        assert scores["mse"] == pytest.approx(1 - bev[sel].mean())
        assert scores["frames"] == len(sel)


def test_metrics_do_not_depend_on_batching_and_restore_modes(ds):
    encoder, head = flat_encoder(), Lookup(ds, torch.randn(len(ds), 1, 16, 16))
    encoder.train()
    head.train()
    a = bev_metrics(encoder, head, ds, batch_size=7, progress=False)
    b = bev_metrics(encoder, head, ds, batch_size=500, progress=False)
    assert a["iou"] == pytest.approx(b["iou"]) and a["ce"] == pytest.approx(b["ce"])
    assert encoder.training and head.training


def test_bad_heads_and_indices_are_refused(ds):
    wide = Lookup(ds, torch.zeros(len(ds), 1, 8, 8))
    with pytest.raises(ValueError, match=r"head: expected BEV logits of shape \(B, 1, 16, 16\)"):
        bev_metrics(flat_encoder(), wide, ds, progress=False)
    with pytest.raises(ValueError, match="indices: expected frames of"):
        bev_metrics(flat_encoder(), wide, ds, [len(ds)], progress=False)
    with pytest.raises(ValueError, match="classifier_head: expected logits of shape"):
        classifier_accuracy(flat_encoder(), wide, ds, progress=False)


def test_batch_iou_counts_cells_over_the_whole_batch():
    target = torch.tensor([[[[1, 1], [0, 0]]], [[[0, 0], [0, 1]]]])
    logits = torch.tensor([[[[5.0, -5], [5, -5]]], [[[-5.0, -5], [-5, -5]]]])
    # Intersection 1 cell, union 4 cells (three predicted or true in frame 0, one in frame 1).
    assert bev_iou(logits, target).item() == pytest.approx(1 / 4)
    assert bev_iou(-torch.ones(1, 1, 2, 2), torch.zeros(1, 1, 2, 2)).item() == 1.0


def test_prototypes_are_class_means_and_classify_themselves(ds):
    idx = np.arange(0, len(ds), 3)
    protos = class_prototypes(ds, idx)
    bev, labels = ds.column("bev")[idx], ds.column("road_class")[idx]
    assert protos.shape == (len(ROAD_CLASSES), 16, 16)
    for c in range(len(ROAD_CLASSES)):
        if (labels == c).any():
            np.testing.assert_allclose(protos[c], bev[labels == c].mean(0))
        else:
            assert np.isnan(protos[c]).all()
    present = np.flatnonzero(~np.isnan(protos).any(axis=(1, 2)))
    acc = prototype_accuracy(protos[present], present, protos)
    assert acc["mean"] == 1.0
    assert acc["per_class"] == {ROAD_CLASSES[c]: 1.0 for c in present}


def test_prototype_accuracy_per_class_by_hand():
    protos = np.full((6, 2, 2), np.nan)
    protos[0], protos[3] = 0.0, 1.0
    probs = np.array([0.1, 0.9, 0.2, 0.7, 0.4])[:, None, None, None] * np.ones((5, 1, 2, 2))
    labels = np.array([0, 0, 3, 3, 3])
    np.testing.assert_array_equal(nearest_prototype(probs, protos), [0, 3, 0, 3, 0])
    acc = prototype_accuracy(probs, labels, protos)
    assert acc["per_class"] == {"straight": 0.5, "t_junction": pytest.approx(1 / 3)}
    assert acc["mean"] == pytest.approx((0.5 + 1 / 3) / 2)
    with pytest.raises(ValueError, match="every class prototype is NaN"):
        nearest_prototype(probs, np.full((6, 2, 2), np.nan))
    with pytest.raises(ValueError, match="do not match"):
        nearest_prototype(probs, np.zeros((6, 3, 3)))


def test_bev_metrics_reports_prototype_accuracy_of_its_reconstructions(ds):
    protos = class_prototypes(ds)
    m = bev_metrics(
        flat_encoder(), Lookup(ds, bev_logits(ds)), ds, prototypes=protos, progress=False
    )
    expected = prototype_accuracy(ds.column("bev"), ds.column("road_class"), protos)
    assert m["prototype_accuracy"]["per_class"] == pytest.approx(expected["per_class"])
    assert m["prototype_accuracy"]["mean"] == pytest.approx(expected["mean"])


def test_classifier_accuracy_per_class(ds):
    labels = torch.from_numpy(ds.column("road_class").copy())
    oracle = Lookup(ds, nn.functional.one_hot(labels, 6).float())
    acc = classifier_accuracy(flat_encoder(), oracle, ds, batch_size=64, progress=False)
    present = [ROAD_CLASSES[c] for c in np.unique(labels.numpy())]
    assert acc == {"per_class": dict.fromkeys(present, 1.0), "mean": 1.0}
    # Always the first present class: accuracy 1 there, 0 elsewhere.
    first = int(labels.min())
    always = Lookup(ds, nn.functional.one_hot(torch.full_like(labels, first), 6).float())
    acc = classifier_accuracy(flat_encoder(), always, ds, progress=False)
    assert acc["per_class"][ROAD_CLASSES[first]] == 1.0
    assert sum(acc["per_class"].values()) == 1.0
    assert acc["mean"] == pytest.approx(1 / len(present))
