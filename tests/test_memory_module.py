"""EmbeddedSequenceDataModule (windows of frozen embeddings) and MemoryPretrainModule."""

import lightning as L
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

import datamodules.embedded_sequences as embedded_sequences
from datamodules.embedded_sequences import EmbeddedSequenceDataModule
from navlab.encoders import MDNRNN, NatureCNN, load_encoder, save_encoder
from navlab.pretrain import MemoryPretrainModule
from navlab.probes import embed_frames
from navlab.storage import FrameDataset, ShardWriter

FRAME = (3, 36, 36)
LENGTHS = {"train": [20, 3, 30, 12, 25], "heldout": [15, 9]}
CNN = {"_target_": "navlab.encoders.NatureCNN", "in_channels": 3, "embedding_dim": 8}


def _write_split(root, lengths, seed):
    """Random frames; the action column is (global row index, episode) so tests can read it."""
    rng = np.random.default_rng(seed)
    columns = {
        "action": ("float32", (2,)),
        "episode": "int64",
        "terminal": "bool",
        "truncated": "bool",
    }
    with ShardWriter(root, frame_shape=FRAME, columns=columns, shard_size=23) as w:
        i = 0
        for ep, n in enumerate(lengths):
            rows = np.arange(i, i + n)
            w.extend(
                rng.integers(0, 256, (n, *FRAME), dtype=np.uint8),
                action=np.stack([rows, np.full(n, ep)], axis=1).astype(np.float32),
                episode=np.full(n, ep),
                terminal=np.zeros(n, bool),
                truncated=rows == i + n - 1,
            )
            i += n


def _artifact(path, seed):
    torch.manual_seed(seed)
    config = {**CNN, "input_size": FRAME[-1]}
    return save_encoder(path, NatureCNN(3, 8, input_size=FRAME[-1]), config)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    for i, (split, lengths) in enumerate(LENGTHS.items()):
        _write_split(root / "fpv_bev" / split, lengths, seed=i)
    return {
        "root": root / "fpv_bev",
        "artifact": _artifact(root / "encoder.pt", 0),
        "other": _artifact(root / "other.pt", 1),
    }


def make_dm(data, **kw):
    args = dict(seq_len=4, batch_size=6, val_fraction=0.3, seed=3, progress=False)
    args.update(kw)
    return EmbeddedSequenceDataModule(data["root"], data["artifact"], **args)


def _reference_z(data, splits):
    """Embeddings of every frame, computed apart from the datamodule."""
    encoder = load_encoder(data["artifact"])
    return np.concatenate(
        [
            embed_frames(encoder, FrameDataset(data["root"] / s).frames(np.arange(n)))
            for s, n in ((s, sum(LENGTHS[s])) for s in splits)
        ]
    )


def test_windows_stay_in_one_episode_and_align_z_with_actions(data):
    dm = make_dm(data, splits=["train", "heldout"])
    dm.setup()
    z_ref = _reference_z(data, ["train", "heldout"])
    ds = [FrameDataset(data["root"] / s) for s in ("train", "heldout")]
    episode = np.concatenate([ds[0].column("episode"), ds[1].column("episode") + 100])
    offset = np.array(
        [0] * sum(LENGTHS["train"]) + [sum(LENGTHS["train"])] * sum(LENGTHS["heldout"])
    )
    seen = {"train": set(), "val": set()}
    for name, batches in (("train", dm.train_set), ("val", dm.val_set)):
        for i in range(20):
            batch = batches[i]
            assert batch["z"].shape == (6, 5, 8) and batch["z"].dtype == torch.float32
            assert batch["action"].shape == (6, 5, 2) and batch["action"].dtype == torch.float32
            # The action column holds each row's index within its split: recover global rows.
            local = batch["action"][..., 0].long().numpy()
            starts = batches.window_starts(i)
            rows = starts[:, None] + np.arange(5)
            assert (local == rows - offset[rows]).all()
            # action[t] is the action recorded at frame t, the frame z[t] embeds.
            np.testing.assert_allclose(batch["z"].numpy(), z_ref[rows], rtol=1e-5, atol=1e-6)
            # One episode per window, never the 3-frame episode (shorter than seq_len + 1).
            assert (episode[rows] == episode[rows[:, :1]]).all()
            assert not (episode[rows] == 1).any()
            seen[name] |= set(episode[rows[:, 0]].tolist())
    assert seen["train"] and seen["val"] and not seen["train"] & seen["val"]


def test_batches_are_a_function_of_seed_and_id(data):
    a, b = make_dm(data), make_dm(data)
    a.setup()
    b.setup()
    loader = list(b.train_dataloader())
    assert len(loader) == len(b.train_order)
    for i, batch in enumerate(loader):
        assert torch.equal(batch["z"], a.train_set[i]["z"])
    other = make_dm(data, seed=4)
    other.setup()
    assert not torch.equal(a.train_set[0]["action"], other.train_set[0]["action"])
    # Validation batches are fixed and drawn with their own seed.
    assert len(list(a.val_dataloader())) == a.val_batches


def test_derived_sizes_and_split_of_usable_episodes(data):
    dm = make_dm(data, batches_per_epoch=None)
    dm.setup()
    (tr_s, tr_e), (va_s, va_e) = dm.split()
    # 4 usable episodes of train (the 3-frame one is left out); 30% -> 1 held out.
    assert len(tr_s) == 3 and len(va_s) == 1
    assert sorted((tr_e - tr_s).tolist() + (va_e - va_s).tolist()) == [12, 20, 25, 30]
    n_train = int((tr_e - tr_s).sum())
    assert len(dm.train_order) == max(1, n_train // (6 * 5)) and dm.batch_size == 6
    fixed = make_dm(data, batches_per_epoch=7)
    fixed.setup()
    assert len(fixed.train_order) == 7


def test_cache_round_trip_skips_the_encoder(data, tmp_path, monkeypatch):
    first = make_dm(data, cache_dir=tmp_path / "cache").prepare()
    files = sorted((tmp_path / "cache").glob("*.npy"))
    assert len(files) == 1
    content = FrameDataset(data["root"] / "train").content_hash
    assert files[0].name.startswith(content[:16])
    np.testing.assert_array_equal(np.load(files[0]), first.z)

    def no_encoder(*args, **kwargs):
        raise AssertionError("the cache should have been used")

    monkeypatch.setattr(embedded_sequences, "load_encoder", no_encoder)
    again = make_dm(data, cache_dir=tmp_path / "cache").prepare()
    np.testing.assert_array_equal(again.z, first.z)
    assert again.content_hash == first.content_hash
    monkeypatch.undo()
    # Another encoder: another cache file and another hash.
    other = EmbeddedSequenceDataModule(
        data["root"], data["other"], seq_len=4, cache_dir=tmp_path / "cache", progress=False
    ).prepare()
    assert len(list((tmp_path / "cache").glob("*.npy"))) == 2
    assert other.content_hash != first.content_hash and not np.allclose(other.z, first.z)
    assert not list((tmp_path / "cache").glob(".*.tmp"))


def test_errors_name_the_setting(data, tmp_path):
    with pytest.raises(ValueError, match=r"seq_len.*31 frames.*longest.*30 frames"):
        make_dm(data, seq_len=30).setup()
    with pytest.raises(FileNotFoundError, match="encoder_artifact"):
        EmbeddedSequenceDataModule(data["root"], tmp_path / "none.pt").prepare()
    with pytest.raises(FileNotFoundError, match="navlab-data"):
        make_dm(data, splits=["missing"]).prepare()
    grey = save_encoder(
        tmp_path / "grey.pt",
        NatureCNN(1, 8, input_size=36),
        {**CNN, "in_channels": 1, "input_size": 36},
    )
    with pytest.raises(ValueError, match="3-channel|1-channel"):
        EmbeddedSequenceDataModule(data["root"], grey, progress=False).prepare()


class _LinearDynamics(torch.utils.data.Dataset):
    """Batches of z_{t+1} = 0.9 z_t + W a_t + 0.05 noise, item i a pure function of i."""

    def __init__(self, n: int, seed: int) -> None:
        self.n, self.seed = n, seed
        self.w = torch.randn(4, 2, generator=torch.Generator().manual_seed(99))

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        g = torch.Generator().manual_seed(self.seed * 10_000 + i)
        a = torch.randn(16, 9, 2, generator=g)
        z = [torch.randn(16, 4, generator=g)]
        for t in range(8):
            z.append(0.9 * z[-1] + a[:, t] @ self.w.T + 0.05 * torch.randn(16, 4, generator=g))
        return {"z": torch.stack(z, dim=1), "action": a}


def _trainer(steps, **kw):
    return L.Trainer(
        max_steps=steps,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        accelerator="cpu",
        **kw,
    )


def test_short_fit_lowers_validation_loss_and_mse():
    L.seed_everything(0)
    module = MemoryPretrainModule(
        MDNRNN(latent_dim=4, action_dim=2, hidden_dim=32, num_gaussians=2),
        lambda p: torch.optim.Adam(p, lr=2e-2),
        lr_final_factor=0.1,
    )
    val = DataLoader(_LinearDynamics(2, seed=1), batch_size=None)
    trainer = _trainer(60, num_sanity_val_steps=0)
    before = trainer.validate(module, val, verbose=False)[0]
    trainer.fit(module, DataLoader(_LinearDynamics(60, seed=0), batch_size=None), val)
    after = trainer.validate(module, val, verbose=False)[0]
    # Measured: NLL 12.4 -> 2.0, MSE 4.4 -> 0.19 (the noise alone gives 0.0025).
    assert after["val/loss"] < before["val/loss"] - 5.0
    assert after["val/mse"] < 0.1 * before["val/mse"]


def test_val_mse_is_the_one_step_predict_error():
    torch.manual_seed(0)
    memory = MDNRNN(latent_dim=4, action_dim=2, hidden_dim=16, num_gaussians=3)
    batch = _LinearDynamics(1, seed=0)[0]
    z, a = batch["z"], batch["action"]
    state, errors = None, []
    for t in range(z.shape[1] - 1):
        pred, state = memory.predict(z[:, t], a[:, t], state)
        errors.append((pred - z[:, t + 1]).pow(2))
    expected = torch.stack(errors).mean()
    module = MemoryPretrainModule(memory, lambda p: torch.optim.SGD(p, lr=0.1))
    torch.testing.assert_close(module.prediction_mse(batch), expected)


def test_learning_rate_decays_linearly_like_the_encoder_module():
    seen = []

    class Spy(L.Callback):
        def on_train_batch_start(self, trainer, *args):
            seen.append(trainer.optimizers[0].param_groups[0]["lr"])

    module = MemoryPretrainModule(
        MDNRNN(latent_dim=4, action_dim=2, hidden_dim=8, num_gaussians=2),
        lambda p: torch.optim.SGD(p, lr=1.0e-2),
        lr_final_factor=0.2,
    )
    _trainer(5, callbacks=[Spy()]).fit(module, DataLoader(_LinearDynamics(5, 0), batch_size=None))
    expected = 1.0e-2 * torch.tensor([1.0, 0.84, 0.68, 0.52, 0.36])
    torch.testing.assert_close(torch.tensor(seen), expected)


def test_fit_on_the_datamodule_logs_both_stages_and_round_trips_the_artifact(data, tmp_path):
    dm = make_dm(data, batches_per_epoch=3, val_batches=2)
    module = MemoryPretrainModule(
        MDNRNN(latent_dim=8, action_dim=2, hidden_dim=16, num_gaussians=2),
        lambda p: torch.optim.Adam(p, lr=1e-3),
    )
    trainer = _trainer(3)
    trainer.fit(module, datamodule=dm)
    assert {"train/loss", "val/loss", "val/mse"} <= set(trainer.callback_metrics)
    config = {
        "_target_": "navlab.encoders.MDNRNN",
        "latent_dim": 8,
        "hidden_dim": 16,
        "num_gaussians": 2,
    }
    path = save_encoder(
        tmp_path / "memory.pt", module.memory, config, dataset_hash=dm.prepare().content_hash
    )
    loaded = load_encoder(path)
    z, a = torch.randn(3, 8), torch.randn(3, 2)
    torch.testing.assert_close(loaded.predict(z, a)[0], module.memory.eval().predict(z, a)[0])
