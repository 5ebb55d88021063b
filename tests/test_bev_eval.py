"""The BEV evaluation tables (Figs. 2.5, 2.6) and the street-view-like shifted set."""

import numpy as np
import pytest
import torch

from navlab.encoders import MDNRNN, BEVDecoder, NatureCNN
from navlab.envs.pointnav.dataset import record_fpv_bev
from navlab.envs.pointnav.shifted import photograph, write_shifted
from navlab.envs.pointnav.town import ROAD_CLASSES
from navlab.probes.bev_eval import (
    anchor_accuracy,
    bev_table,
    evaluate_bev,
    evaluate_sequences,
    sequence_table,
)
from navlab.probes.bev_probe import class_prototypes, nearest_prototype
from navlab.rl.robustness import AnchorStateCheck
from navlab.storage import FrameDataset

TOWN = {"size": (3, 3), "tile_m": 12.0}


@pytest.fixture(scope="module")
def splits(tmp_path_factory):
    root = tmp_path_factory.mktemp("fpv_bev")
    common = dict(bev_size=16, bev_metres=16.0, town_kwargs=TOWN, progress=False)
    train = record_fpv_bev(root / "train", num_frames=300, town_seeds=[0], **common)
    test = record_fpv_bev(root / "heldout", num_frames=300, town_seeds=[4], seed=1, **common)
    return FrameDataset(train), FrameDataset(test)


@pytest.fixture(scope="module")
def models():
    torch.manual_seed(0)
    encoder = NatureCNN(in_channels=3, embedding_dim=8).eval()
    return encoder, BEVDecoder(embedding_dim=8, bev_size=16).eval()


def test_anchor_accuracy_is_the_nearest_labelled_anchor_per_class():
    asc = AnchorStateCheck.from_anchors(
        torch.tensor([[0.0, 0.0], [10.0, 0.0]]), torch.tensor([0, 3])
    )
    z = torch.tensor([[1.0, 0.0], [9.0, 0.0], [6.0, 0.0], [2.0, 1.0]])
    result = anchor_accuracy(asc, z, np.array([0, 3, 0, 3]))
    # class 0: frames 0 (anchor 0, right) and 2 (anchor 1, wrong); class 3: 1 right, 3 wrong
    assert result["per_class"] == {ROAD_CLASSES[0]: 0.5, ROAD_CLASSES[3]: 0.5}
    assert result["mean"] == 0.5


def test_class_table_counts_the_heldout_frames_and_writes_one_row_per_class(splits, models):
    train, test = splits
    encoder, decoder = models
    labels = train.column("road_class")
    asc = AnchorStateCheck.from_anchors(torch.randn(len(labels), 8), torch.tensor(labels))
    result = evaluate_bev(encoder, train, test, asc, decoder=decoder, max_frames=100, seed=0)
    assert result["frames"] == 100 == sum(result["class_frames"].values())
    assert set(result["reconstruction"]["per_class"]) == set(result["class_frames"])
    table = bev_table(result, title="t")
    assert table.count("\n| ") == 1 + len(result["class_frames"]) + 1  # header, classes, mean
    again = evaluate_bev(encoder, train, test, asc, decoder=decoder, max_frames=100, seed=0)
    assert again == result


def test_sequence_rows_match_a_hand_computed_decode(splits, models):
    train, test = splits
    encoder, decoder = models
    result = evaluate_sequences(
        encoder, decoder, train, test, episodes=1, min_frames=20, max_frames=300
    )
    (row,) = result["rows"]
    assert result["modes"] == ["perception"] and row["observation_kept"] == 1.0
    starts, ends = test.episodes()
    s, e = int(starts[row["episode"]]), int(ends[row["episode"]])
    assert row["frames"] == e - s
    with torch.no_grad():
        x = torch.from_numpy(test.frames(np.arange(s, e))).float() / 255
        probs = decoder(encoder(x)).sigmoid().numpy()
    labels = test.column("road_class")[s:e]
    rng = np.random.default_rng(0)
    protos = class_prototypes(train, np.sort(rng.choice(300, size=300, replace=False)))
    acc = nearest_prototype(probs, protos) == labels
    mse = ((probs[:, 0] - test.column("bev")[s:e]) ** 2).mean(axis=(1, 2))
    for c in np.unique(labels):
        got = row["per_class"][ROAD_CLASSES[c]]
        assert got["acc"] == pytest.approx(acc[labels == c].mean())
        assert got["mse"] == pytest.approx(mse[labels == c].mean(), rel=1e-5)


def test_tsc_rows_keep_every_frame_below_any_bar_and_only_the_first_above_it(splits, models):
    train, test = splits
    encoder, decoder = models
    memory = MDNRNN(latent_dim=8, hidden_dim=16, num_gaussians=2).eval()
    labels = train.column("road_class")
    asc = AnchorStateCheck.from_anchors(torch.randn(len(labels), 8), torch.tensor(labels))
    common = dict(asc=asc, memory=memory, episodes=1, min_frames=20, max_frames=300)
    low = evaluate_sequences(encoder, decoder, train, test, rho=-2.0, **common)
    assert low["modes"] == ["perception", "asc", "tsc", "asc_tsc"]
    rows = {r["mode"]: r for r in low["rows"]}
    # cosine >= -1 > rho: TSC keeps every observation, so it decodes what perception does
    assert rows["tsc"]["observation_kept"] == 1.0
    assert rows["tsc"]["per_class"] == rows["perception"]["per_class"]
    high = {
        r["mode"]: r
        for r in evaluate_sequences(encoder, decoder, train, test, rho=2.0, **common)["rows"]
    }
    assert high["tsc"]["observation_kept"] == pytest.approx(1 / high["tsc"]["frames"])
    assert "| tsc |" in sequence_table(low, title="t")
    with pytest.raises(ValueError, match="sequences.min_frames"):
        evaluate_sequences(encoder, decoder, train, test, min_frames=10_000)


def test_shifted_set_is_class_balanced_relabelled_rows_seen_from_a_higher_camera(splits, tmp_path):
    _, test = splits
    dest = write_shifted(test.root, tmp_path / "shifted", per_class=5, seed=3, progress=False)
    shifted = FrameDataset(dest)
    counts = np.bincount(test.column("road_class"), minlength=6)
    assert len(shifted) == int(np.minimum(counts, 5).sum())
    assert (np.bincount(shifted.column("road_class"), minlength=6) == np.minimum(counts, 5)).all()
    assert (shifted.column("episode") == np.arange(len(shifted))).all()  # no temporal order
    # each row is a source row: same pose, BEV and class
    pose, src_pose = shifted.column("pose"), test.column("pose")
    for i in range(len(shifted)):
        (r,) = np.flatnonzero((src_pose == pose[i]).all(axis=1))[:1]
        assert np.array_equal(test.column("bev")[r], shifted.column("bev")[i])
        assert test.column("road_class")[r] == shifted.column("road_class")[i]
        assert not np.array_equal(test.frames([r]), shifted.frames([i]))
    # the camera height is applied: only the views change with it
    plain = dict(per_class=5, seed=3, blur_sigma=0.0, jpeg_quality=100, progress=False)
    a = FrameDataset(write_shifted(test.root, tmp_path / "a", camera_height_m=2.5, **plain))
    b = FrameDataset(write_shifted(test.root, tmp_path / "b", camera_height_m=1.0, **plain))
    assert np.array_equal(a.column("pose"), b.column("pose"))
    assert not np.array_equal(a.frames([0]), b.frames([0]))
    again = write_shifted(test.root, tmp_path / "again", per_class=5, seed=3, progress=False)
    assert FrameDataset(again).content_hash == shifted.content_hash
    with pytest.raises(ValueError, match="jpeg_quality"):
        write_shifted(test.root, tmp_path / "bad", jpeg_quality=0)


def test_photograph_blurs_and_compresses():
    image = np.zeros((32, 32, 3), np.uint8)
    image[:, 16:] = 255
    blurred = photograph(image, blur_sigma=1.0, jpeg_quality=100)
    assert 0 < blurred[0, 15, 0] < 255 and blurred[0, 0, 0] == 0
    assert np.array_equal(photograph(image, blur_sigma=0.0, jpeg_quality=100), image)
