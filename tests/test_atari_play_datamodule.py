import numpy as np
import pytest
import torch
from conftest import write_game

from datamodules.atari_play import AtariPlayDataModule, EpochBatches
from navlab.samplers import TCNSampler
from navlab.storage import DatasetError


@pytest.fixture
def two_games(tmp_path):
    write_game(tmp_path / "A", [30, 40, 25, 50])
    write_game(tmp_path / "B", [60, 45, 35], value_offset=100)
    return tmp_path


def make_dm(root, **kw):
    def sampler(index):
        return TCNSampler(index, pos_distance=3)

    args = dict(frame_stack=2, batch_size=16, val_fraction=0.25, num_workers=0, seed=3)
    args.update(kw)
    return AtariPlayDataModule(root, ["A", "B"], sampler, **args)


def test_split_is_by_episode_disjoint_and_covers_both_games(two_games):
    dm = make_dm(two_games)
    tr, va = dm.split()
    train = {(int(s), int(e)) for s, e in zip(tr.starts, tr.ends, strict=True)}
    val = {(int(s), int(e)) for s, e in zip(va.starts, va.ends, strict=True)}
    assert not train & val and len(train | val) == 7
    offsets = dm.prepare().offsets
    # Each game keeps at least one episode on each side.
    for lo, hi in zip(offsets[:-1], offsets[1:], strict=True):
        assert any(lo <= s < hi for s, _ in val) and any(lo <= s < hi for s, _ in train)
    assert make_dm(two_games).split()[1].starts.tolist() == va.starts.tolist()
    # Tasks follow the games.
    assert set(va.task.tolist()) == {0, 1} and (tr.task == (tr.starts >= offsets[1])).all()


def test_batches_hold_the_sampled_frames(two_games):
    dm = make_dm(two_games)
    dm.setup()
    batch = dm.train_set[5]
    assert set(batch) == {"anchor", "positive", "negative"}
    assert batch["anchor"].shape == (16, 2, 8, 8) and batch["anchor"].dtype == torch.uint8
    # Recompute the indices the batch was drawn from and check the frames against the writer's
    # fill rule: game A frame i holds i, game B frame j holds 100 + j (mod 256).
    idx = dm.train_set.sampler.sample(np.random.default_rng([3, 5]), 16)
    a_end = dm.prepare().offsets[1]
    expected = np.where(idx["anchor"] < a_end, idx["anchor"], 100 + idx["anchor"] - a_end) % 256
    assert (batch["anchor"][:, -1, 0, 0].numpy() == expected).all()


def test_batch_depends_only_on_seed_and_id(two_games):
    a, b = make_dm(two_games), make_dm(two_games, num_workers=2)
    a.setup()
    b.setup()
    loader = b.train_dataloader()
    b_batches = list(loader)
    assert len(b_batches) == len(loader)
    for i in (0, 3, len(b_batches) - 1):
        assert torch.equal(a.train_set[i]["negative"], b_batches[i]["negative"])
    other = make_dm(two_games, seed=4)
    other.setup()
    assert not torch.equal(a.train_set[0]["anchor"], other.train_set[0]["anchor"])


def test_epoch_order_continues_an_interrupted_epoch():
    order = EpochBatches(5)
    assert list(order) == [0, 1, 2, 3, 4]
    order.set_epoch(2)
    assert list(order) == [10, 11, 12, 13, 14]
    order.start = 3
    order.set_epoch(2)  # Lightning calls this again on resume: the start must survive
    assert list(order) == [13, 14] and len(order) == 5
    order.set_epoch(3)
    assert list(order) == [15, 16, 17, 18, 19]


def test_missing_game_names_the_directory(two_games):
    dm = AtariPlayDataModule(two_games, ["A", "Nope"], TCNSampler)
    with pytest.raises(FileNotFoundError, match=r"Nope.*navlab-data data.games=\[Nope\]"):
        dm.prepare()


def test_truncated_shard_is_reported_by_file(two_games):
    shard = sorted((two_games / "B").glob("frames-*.npy"))[1]
    shard.write_bytes(shard.read_bytes()[:100])
    with pytest.raises(DatasetError, match=shard.name):
        make_dm(two_games).prepare()
