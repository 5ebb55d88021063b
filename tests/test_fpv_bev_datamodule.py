"""FPV/BEV datamodule: sampler batches with per-frame columns at a frame key's indices."""

from functools import partial

import numpy as np
import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from datamodules.atari_play import PlayFrames
from datamodules.fpv_bev import FPVBEVDataModule
from navlab.envs.pointnav.dataset import record_fpv_bev
from navlab.samplers import PlayIndex, TCNSampler, UniformSampler
from navlab.storage import FrameDataset

TOWN = {"size": [3, 3], "tile_m": 12.0}
COLUMNS = {"target": ("bev", "anchor"), "label": ("road_class", "anchor")}
POS = 4


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    root = tmp_path_factory.mktemp("fpv_bev")
    common = dict(town_kwargs=TOWN, episode_s=3.0, progress=False)
    record_fpv_bev(root / "train", num_frames=400, town_seeds=[0], **common)
    record_fpv_bev(root / "heldout", num_frames=150, town_seeds=[5], seed=1, **common)
    return root


def make_dm(root, sampler=None, **kw):
    args = dict(batch_size=16, val_fraction=0.25, seed=3, columns=COLUMNS)
    args.update(kw)
    return FPVBEVDataModule(root, sampler or partial(TCNSampler, pos_distance=POS), **args)


def drawn(dm, i):
    """The indices batch ``i`` of the train set was drawn from."""
    return dm.train_set.sampler.sample(np.random.default_rng([dm.seed, i]), dm.batch_size)


def test_batch_holds_frames_and_the_anchors_bev_and_class(root):
    dm = make_dm(root)
    dm.setup()
    ds = FrameDataset(root / "train")
    batch = dm.train_set[2]
    assert set(batch) == {"anchor", "positive", "negative", "target", "label"}
    assert batch["anchor"].shape == (16, 3, 84, 84) and batch["anchor"].dtype == torch.uint8
    assert batch["target"].shape == (16, 1, 64, 64) and batch["target"].dtype == torch.uint8
    assert batch["label"].shape == (16,) and batch["label"].dtype == torch.int64
    idx = drawn(dm, 2)
    np.testing.assert_array_equal(batch["target"][:, 0].numpy(), ds.column("bev")[idx["anchor"]])
    np.testing.assert_array_equal(batch["label"].numpy(), ds.column("road_class")[idx["anchor"]])
    np.testing.assert_array_equal(batch["negative"].numpy(), ds.frames(idx["negative"]))
    # A BEV of another key differs: the column follows the anchors, not any frame.
    assert not np.array_equal(ds.column("bev")[idx["negative"]], batch["target"][:, 0].numpy())


def test_positives_lie_within_pos_distance_in_the_anchors_episode(root):
    dm = make_dm(root)
    dm.setup()
    episode = FrameDataset(root / "train").column("episode")
    for i in range(5):
        idx = drawn(dm, i)
        a, p, n = idx["anchor"], idx["positive"], idx["negative"]
        assert (np.abs(p - a) >= 1).all() and (np.abs(p - a) <= POS).all()
        # The negative lies beyond the positive, on the same side.
        assert (np.sign(n - a) == np.sign(p - a)).all() and (np.abs(n - a) > np.abs(p - a)).all()
        assert (episode[p] == episode[a]).all() and (episode[n] == episode[a]).all()


def test_split_is_by_episode_and_batches_depend_only_on_the_seed(root):
    dm = make_dm(root)
    train, val = dm.split()
    assert len(val.starts) >= 1 and len(train.starts) >= 1
    assert not set(train.starts.tolist()) & set(val.starts.tolist())
    dm.setup()
    again = make_dm(root)
    again.setup()
    for key in ("anchor", "target", "label"):
        assert torch.equal(dm.train_set[7][key], again.train_set[7][key])
    assert torch.equal(dm.val_set[0]["target"], again.val_set[0]["target"])
    other = make_dm(root, seed=4)
    other.setup()
    assert not torch.equal(dm.train_set[7]["target"], other.train_set[7]["target"])
    # The loader yields the train set's batches in order.
    loader_batches = list(dm.train_dataloader())
    assert len(loader_batches) == len(dm.train_order)
    assert torch.equal(loader_batches[1]["label"], dm.train_set[1]["label"])


def test_uniform_sampler_draws_frames_of_its_episodes_only():
    index = PlayIndex.from_episodes([0, 10, 30], [4, 20, 31])
    sampler = UniformSampler(index)
    assert sampler.frame_keys == ("anchor",)
    got = sampler.sample(np.random.default_rng(0), 6000)["anchor"]
    allowed = [*range(0, 4), *range(10, 20), 30]
    counts = np.bincount(got, minlength=31)
    assert set(np.flatnonzero(counts)) == set(allowed)
    # Uniform over the 15 frames: each near 400 draws (binomial sd ~ 19).
    assert np.abs(counts[allowed] - 400).max() < 100
    same = sampler.sample(np.random.default_rng(0), 6000)["anchor"]
    np.testing.assert_array_equal(got, same)
    assert list(UniformSampler(index, key="image").sample(np.random.default_rng(0), 2)) == ["image"]
    empty = PlayIndex.from_episodes([0], [3])
    empty = PlayIndex(
        empty.starts[:0], empty.ends[:0], empty.task[:0], empty.reward, empty.terminal
    )
    with pytest.raises(ValueError, match="UniformSampler: the split holds no frames"):
        UniformSampler(empty)


def test_uniform_batches_and_frame_stacks(root):
    dm = make_dm(root, sampler=UniformSampler, frame_stack=2, columns={"target": ["bev", "anchor"]})
    dm.setup()
    batch = dm.train_set[0]
    assert set(batch) == {"anchor", "target"}
    assert batch["anchor"].shape == (16, 6, 84, 84)
    ds = FrameDataset(root / "train")
    idx = drawn(dm, 0)["anchor"]
    # The stack's last frame is the anchor's own.
    np.testing.assert_array_equal(batch["anchor"][:, 3:].numpy(), ds.frames(idx))
    np.testing.assert_array_equal(batch["target"][:, 0].numpy(), ds.column("bev")[idx])


def test_columns_gather_across_splits(root):
    dm = make_dm(root, games=["train", "heldout"], sampler=UniformSampler)
    dm.setup()
    frames = dm.prepare()
    a, b = FrameDataset(root / "train"), FrameDataset(root / "heldout")
    idx = np.array([len(a) + 3, 5, len(a) + len(b) - 1, 0])
    expected = np.concatenate([a.column("bev"), b.column("bev")])[idx]
    np.testing.assert_array_equal(frames.gather("bev", idx), expected)
    np.testing.assert_array_equal(
        frames.gather("town", idx), np.concatenate([a.column("town"), b.column("town")])[idx]
    )
    assert frames.gather("bev", idx[:0]).shape == (0, 64, 64)
    assert isinstance(frames, PlayFrames)


def test_hydra_node_instantiates_with_list_columns(root):
    node = OmegaConf.create(
        {
            "_target_": "datamodules.fpv_bev.FPVBEVDataModule",
            "root": str(root),
            "batch_size": 4,
            "seed": 0,
            "columns": {"target": ["bev", "anchor"]},
            "sampler": {"_target_": "navlab.samplers.UniformSampler", "_partial_": True},
        }
    )
    dm = instantiate(node)
    dm.setup()
    assert dm.games == ["train"] and dm.train_set[0]["target"].shape == (4, 1, 64, 64)


@pytest.mark.parametrize(
    ("columns", "match"),
    [
        ({"target": ["bev", "query"]}, r"columns.target: frame key 'query' is not one of"),
        ({"target": ["depth", "anchor"]}, r"columns.target: .*train has no column 'depth'"),
        ({"positive": ["bev", "anchor"]}, r"columns.positive: the batch key .* a frame key"),
        ({"target": ["bev"]}, r"columns.target: expected \[column, frame key\]"),
        ({"target": "bev"}, r"columns.target: expected \[column, frame key\]"),
    ],
)
def test_bad_columns_are_refused_by_name(root, columns, match):
    with pytest.raises(ValueError, match=match):
        make_dm(root, columns=columns).setup()


def test_missing_split_names_the_recording_command(root):
    dm = make_dm(root, games=["train", "nope"])
    with pytest.raises(FileNotFoundError, match=r"nope.*navlab-data data=fpv_bev"):
        dm.prepare()
