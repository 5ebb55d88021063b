"""ASC (eq. 2.7), TSC (eq. 2.8) and their TorchRL transform."""

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs import EnvBase, RenameTransform, TransformedEnv
from torchrl.envs.utils import check_env_specs

from navlab.encoders import MDNRNN, NatureCNN, save_encoder
from navlab.probes import embed_frames
from navlab.rl import FrozenEncoder, make_env
from navlab.rl.robustness import (
    AnchorStateCheck,
    RobustnessTransform,
    TemporalStateCheck,
    build_anchors,
    load_anchors,
    make_robustness,
    save_anchors,
)
from navlab.storage import FrameDataset, ShardWriter

D = 3
MEMORY = {
    "_target_": "navlab.encoders.MDNRNN",
    "latent_dim": D,
    "hidden_dim": 8,
    "num_gaussians": 2,
}


def _random_memory(seed: int = 0) -> MDNRNN:
    torch.manual_seed(seed)
    return MDNRNN(latent_dim=D, action_dim=2, hidden_dim=8, num_gaussians=2).eval()


def _constant_memory(c: torch.Tensor) -> MDNRNN:
    """A memory whose prediction is ``c`` (D,) whatever its input: every mean's bias is c."""
    memory = _random_memory()
    with torch.no_grad():
        memory.head.weight.zero_()
        k = memory.num_gaussians
        memory.head.bias.zero_()
        memory.head.bias[k : k + k * D] = c.repeat(k)
    return memory


# ---------------------------------------------------------------------------- ASC


@pytest.mark.parametrize("metric", ["l2", "cosine"])
def test_asc_returns_the_brute_force_nearest_anchor(metric):
    g = torch.Generator().manual_seed(0)
    anchors = torch.randn(40, 5, generator=g)
    z = torch.randn(25, 5, generator=g)
    z[3] = anchors[17]  # an exact hit
    z[4] = 3.0 * anchors[8]  # same direction, far away: cosine picks 8, l2 need not
    asc = AnchorStateCheck.from_anchors(anchors, metric=metric)
    z_bar, index, score = asc(z)
    a, q = anchors.double().numpy(), z.double().numpy()
    for i in range(len(q)):
        if metric == "l2":
            d = [math.sqrt(sum((q[i, j] - a[n, j]) ** 2 for j in range(5))) for n in range(40)]
            best = int(np.argmin(d))
            assert score[i].item() == pytest.approx(d[best], abs=1e-5)
        else:
            s = [
                float(q[i] @ a[n] / np.linalg.norm(q[i]) / np.linalg.norm(a[n])) for n in range(40)
            ]
            best = int(np.argmax(s))
            assert score[i].item() == pytest.approx(s[best], abs=1e-5)
        assert index[i].item() == best
        assert torch.equal(z_bar[i], anchors[best])
    assert index[3].item() == 17
    if metric == "cosine":
        assert index[4].item() == 8 and score[4].item() == pytest.approx(1.0, abs=1e-6)
    else:
        assert score[3].item() == 0.0


def test_asc_artifact_round_trip_and_shape_errors(tmp_path):
    anchors = torch.randn(6, D)
    labels = torch.tensor([0, 0, 1, 2, 2, 5])
    path = save_anchors(tmp_path / "anchors.pt", AnchorStateCheck.from_anchors(anchors, labels))
    loaded = load_anchors(path, metric="cosine")
    assert torch.equal(loaded.anchors, anchors) and torch.equal(loaded.labels, labels)
    assert loaded.metric == "cosine" and loaded.num_anchors == 6 and loaded.dim == D
    with pytest.raises(ValueError, match=r"AnchorStateCheck: z: expected shape \(B, 3\)"):
        loaded(torch.zeros(2, 4))
    with pytest.raises(ValueError, match="metric"):
        AnchorStateCheck(4, D, metric="manhattan")
    with pytest.raises(ValueError, match=r"labels: expected shape \(6,\)"):
        AnchorStateCheck.from_anchors(anchors, labels[:3])


def test_build_anchors_embeds_the_chosen_frames_per_class(tmp_path):
    rng = np.random.default_rng(0)
    classes = np.array([0, 1, 1, 2, 0, 1, 1, 2, 2, 2, 0, 1])
    columns = {"road_class": "int64", "episode": "int64"}
    with ShardWriter(tmp_path / "ds", frame_shape=(1, 36, 36), columns=columns) as w:
        w.extend(
            rng.integers(0, 256, (12, 1, 36, 36), dtype=np.uint8),
            road_class=classes,
            episode=np.zeros(12, np.int64),
        )
    dataset = FrameDataset(tmp_path / "ds")
    torch.manual_seed(0)
    encoder = NatureCNN(1, 4, input_size=36).eval()
    indices = np.arange(1, 12)  # frame 0 is not offered
    asc = build_anchors(encoder, dataset, indices, per_class=2, seed=5)
    labels = asc.labels.numpy()
    assert sorted(labels.tolist()) == [0, 0, 1, 1, 2, 2]
    # Which frames: recover each anchor's frame by its embedding.
    every = embed_frames(encoder, dataset.frames(np.arange(12)))
    rows = [int(np.argmin(np.abs(every - a).sum(1))) for a in asc.anchors.numpy()]
    np.testing.assert_allclose(asc.anchors.numpy(), every[rows], atol=1e-6)
    assert 0 not in rows and (classes[rows] == labels).all() and rows == sorted(rows)
    again = build_anchors(encoder, dataset, indices, per_class=2, seed=5)
    assert torch.equal(again.anchors, asc.anchors)
    whole = build_anchors(encoder, dataset, indices, labels_column=None)
    assert whole.num_anchors == 11 and (whole.labels == -1).all()
    with pytest.raises(ValueError, match="per_class needs a labels_column"):
        build_anchors(encoder, dataset, indices, labels_column=None, per_class=2)


# ---------------------------------------------------------------------------- TSC


def _unit(*v):
    return torch.tensor(v, dtype=torch.float32)


def test_tsc_keeps_confident_observations_and_falls_back_below_rho():
    c = _unit(1.0, 0.0, 0.0)
    tsc = TemporalStateCheck(_constant_memory(c), rho=0.8)
    a = torch.zeros(2, 2)
    z0 = torch.stack([_unit(0.0, 1.0, 0.0), _unit(0.0, 0.0, 2.0)])
    out, used, tau = tsc.step(z0, a)
    # First step after reset: no prediction, the observation stays.
    assert torch.equal(out, z0) and used.all() and tau.isnan().all()
    # cos = 0.9 (kept) for stream 0, cos = 0.5 (replaced by the prediction c) for stream 1.
    z1 = torch.stack([_unit(0.9, math.sqrt(1 - 0.81), 0.0), _unit(0.5, 0.0, math.sqrt(0.75))])
    out, used, tau = tsc.step(z1, a)
    torch.testing.assert_close(tau, torch.tensor([0.9, 0.5]))
    assert used.tolist() == [True, False]
    assert torch.equal(out[0], z1[0]) and torch.allclose(out[1], c, atol=1e-6)
    # Exactly at rho: kept.
    z2 = _unit(0.8, 0.6, 0.0).expand(2, 3)
    assert tsc.step(z2, a)[1].all()
    # No frame: the prediction, for every stream.
    out, used, tau = tsc.step(None, a)
    assert torch.allclose(out, c.expand(2, 3), atol=1e-6) and not used.any()
    assert tau.isnan().all()
    # A frame for one stream only.
    out, used, _ = tsc.step(z2, a, observed=torch.tensor([False, True]))
    assert used.tolist() == [False, True] and torch.allclose(out[0], c, atol=1e-6)


def test_tsc_mse_confidence_is_exp_of_minus_the_mean_squared_error():
    c = _unit(1.0, 2.0, 3.0)
    tsc = TemporalStateCheck(_constant_memory(c), rho=0.8, confidence="mse")
    a = torch.zeros(2, 2)
    tsc.step(torch.zeros(2, D), a)
    # Squared errors (0.09, 0, 0) -> mse 0.03 -> tau 0.970 (kept); (1, 1, 1) -> 0.368 (not).
    z = torch.stack([c + _unit(0.3, 0.0, 0.0), c + 1.0])
    out, used, tau = tsc.step(z, a)
    torch.testing.assert_close(tau, torch.tensor([math.exp(-0.03), math.exp(-1.0)]))
    assert used.tolist() == [True, False] and torch.allclose(out[1], c, atol=1e-6)


def _chain(memory, first, actions):
    """Reference: output_0 = first, output_t = predict(output_{t-1}, actions[t - 1]), one stream."""
    out, state = [first[None]], None
    for a in actions:
        pred, state = memory.predict(out[-1], a[None], state)
        out.append(pred)
    return torch.cat(out)


def test_tsc_carries_the_lstm_state_and_resets_per_stream():
    memory = _random_memory(1)
    tsc = TemporalStateCheck(memory, rho=2.0)  # cosine < 2: every prediction is used
    g = torch.Generator().manual_seed(0)
    z = torch.randn(7, 2, D, generator=g)
    a = torch.randn(7, 2, 2, generator=g)
    outs = []
    for t in range(7):
        if t == 4:
            tsc.reset(torch.tensor([True, False]))
        outs.append(tsc.step(z[t], a[t - 1] if t else torch.zeros(2, 2))[0])
    outs = torch.stack(outs)
    with torch.no_grad():
        stream1 = _chain(memory, z[0, 1], a[:6, 1])
        stream0 = torch.cat([_chain(memory, z[0, 0], a[:3, 0]), _chain(memory, z[4, 0], a[4:6, 0])])
    torch.testing.assert_close(outs[:, 1], stream1)
    torch.testing.assert_close(outs[:, 0], stream0)
    # rho below any cosine: the observations pass through untouched.
    keep = TemporalStateCheck(memory, rho=-2.0)
    for t in range(3):
        out, used, _ = keep.step(z[t], a[t])
        assert torch.equal(out, z[t]) and used.all()


def test_tsc_errors():
    tsc = TemporalStateCheck(_random_memory(), rho=0.8)
    with pytest.raises(ValueError, match="no frame and no previous output"):
        tsc.step(None, torch.zeros(2, 2))
    tsc.step(torch.zeros(2, D), torch.zeros(2, 2))
    with pytest.raises(ValueError, match="reset"):
        tsc.step(torch.zeros(3, D), torch.zeros(3, 2))
    with pytest.raises(ValueError, match=r"action_prev must have shape \(B, 2\)"):
        tsc.step(torch.zeros(2, D), torch.zeros(2, 3))
    with pytest.raises(ValueError, match="confidence"):
        TemporalStateCheck(_random_memory(), confidence="l1")
    tsc.reset()
    assert tsc.step(torch.zeros(3, D), torch.zeros(3, 2))[0].shape == (3, D)


# ---------------------------------------------------------------------------- transform


class _Flat(nn.Module):
    """A fixed linear encoder of (N, 1, 4, 4) images."""

    in_channels = 1

    def __init__(self) -> None:
        super().__init__()
        self.linear = nn.Linear(16, D)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.linear(x.flatten(1))


class _ToyEnv(EnvBase):
    """Env b's episodes last lengths[b] steps; random pixels and goals; control = last action;
    ``frame`` says a camera frame arrived: at even steps of an episode."""

    def __init__(self, lengths=(3, 5)) -> None:
        n = len(lengths)
        super().__init__(batch_size=torch.Size([n]))
        self.lengths = torch.tensor(lengths)
        self.observation_spec = Composite(
            pixels=Bounded(0, 255, (n, 1, 4, 4), dtype=torch.uint8),
            goal=Unbounded((n, 2)),
            control=Unbounded((n, 2)),
            frame=Binary(n=1, shape=(n, 1), dtype=torch.bool),
            shape=(n,),
        )
        self.action_spec = Bounded(-1.0, 1.0, (n, 2))
        self.reward_spec = Unbounded((n, 1))
        self.gen = torch.Generator().manual_seed(0)
        self.t = torch.zeros(n, dtype=torch.int64)
        self.obs: TensorDict | None = None

    def _fresh(self, control: torch.Tensor) -> TensorDict:
        n = self.batch_size[0]
        return TensorDict(
            pixels=torch.randint(0, 256, (n, 1, 4, 4), generator=self.gen, dtype=torch.uint8),
            goal=torch.randn(n, 2, generator=self.gen),
            control=control,
            frame=(self.t % 2 == 0)[:, None],
            batch_size=self.batch_size,
        )

    def _reset(self, tensordict):
        n = self.batch_size[0]
        mask = torch.ones(n, dtype=torch.bool)
        if tensordict is not None and "_reset" in tensordict:
            mask = tensordict["_reset"].reshape(-1)
        self.t[mask] = 0
        fresh = self._fresh(torch.zeros(n, 2))
        obs = fresh if self.obs is None else self.obs.clone()
        obs[mask] = fresh[mask]
        self.obs = obs
        done = torch.zeros(n, 1, dtype=torch.bool)
        return obs.clone().update({"done": done, "terminated": done.clone()})

    def _step(self, tensordict):
        self.t += 1
        self.obs = self._fresh(tensordict["action"].clone())
        done = (self.t >= self.lengths)[:, None]
        return self.obs.clone().update(
            {"reward": torch.zeros(len(done), 1), "done": done, "terminated": done.clone()}
        )

    def _set_seed(self, seed):
        self.gen.manual_seed(seed or 0)


def _env(robustness, num_stack=1):
    torch.manual_seed(3)
    encoder = FrozenEncoder(_Flat(), num_stack=num_stack, extra_keys=("goal",), keep_pixels=True)
    env = TransformedEnv(_ToyEnv(), encoder)
    return env.append_transform(robustness)


def _rollout(env, steps=12):
    g = torch.Generator().manual_seed(1)

    def policy(td):
        return td.set("action", torch.rand(2, 2, generator=g) * 2 - 1)

    return env.rollout(steps, policy, break_when_any_done=False)


def _embed(env, pixels):
    """(*S, 1, 4, 4) uint8 -> (*S, D), the toy encoder applied outside the env."""
    encoder = env.transform[0].encoder
    with torch.no_grad():
        z = encoder(pixels.reshape(-1, 1, 4, 4).float() / 255.0)
    return z.reshape(*pixels.shape[:-3], D)


def test_transform_applies_asc_and_passes_extras_through():
    anchors = torch.randn(9, D, generator=torch.Generator().manual_seed(2))
    asc = AnchorStateCheck.from_anchors(anchors)
    env = _env(RobustnessTransform(asc, None))
    td = _rollout(env)
    z = _embed(env, td["pixels"])  # (2, T, D)
    expected = torch.stack([asc(z[b])[0] for b in range(2)])
    torch.testing.assert_close(td["embedding"][..., :D], expected)
    torch.testing.assert_close(td["embedding"][..., D:], td["goal"])
    assert td["tsc_used_observation"].all()
    check_env_specs(env)


def test_transform_runs_tsc_per_env_across_resets():
    memory = _random_memory(4)
    env = _env(RobustnessTransform(None, TemporalStateCheck(memory, rho=2.0)))
    td = _rollout(env, 12)
    done = td["next", "done"][..., 0]
    assert done[0].sum() >= 3 and done[1].sum() >= 2  # both envs restart, at different steps
    z = _embed(env, td["pixels"])
    for b in range(2):
        starts = [0] + [t + 1 for t in range(11) if done[b, t]]
        expected = []
        with torch.no_grad():
            for s, e in zip(starts, starts[1:] + [12], strict=True):
                # control[t] is the action applied before observation t.
                expected.append(_chain(memory, z[b, s], td["control"][b, s + 1 : e]))
        torch.testing.assert_close(td["embedding"][b, :, :D], torch.cat(expected))
        used = td["tsc_used_observation"][b, :, 0]
        assert used.tolist() == [t in starts for t in range(12)]
        torch.testing.assert_close(td["embedding"][b, :, D:], td["goal"][b])
    # The control the env reports is the policy's previous action, zeros after a reset.
    assert torch.equal(td["next", "control"], td["action"])
    check_env_specs(env)


def test_transform_predicts_where_no_frame_arrived():
    c = _unit(0.5, -1.0, 2.0)
    tsc = TemporalStateCheck(_constant_memory(c), rho=-2.0)  # keep every frame that arrives
    env = _env(RobustnessTransform(None, tsc, frame_key="frame"))
    td = _rollout(env, 10)
    frame = td["frame"][..., 0]
    assert frame.any() and not frame.all()
    z = _embed(env, td["pixels"])
    expected = torch.where(frame[..., None], z, c)
    torch.testing.assert_close(td["embedding"][..., :D], expected)
    assert torch.equal(td["tsc_used_observation"][..., 0], frame)


def test_transform_refuses_embedding_stacks_and_wrong_widths():
    tsc = TemporalStateCheck(_random_memory(), rho=0.8)
    with pytest.raises(ValueError, match="num_stack=2.*num_stack=1"):
        _env(RobustnessTransform(None, tsc), num_stack=2)
    # A FrozenEncoder of (D + 1)-dim embeddings cannot feed (D + 2)-dim anchors.
    catch = make_env("navlab/Catch-v0", num_envs=2)
    torch.manual_seed(0)
    catch = catch.append_transform(FrozenEncoder(NatureCNN(1, D + 1), num_stack=1))
    wide = AnchorStateCheck.from_anchors(torch.randn(4, D + 2))
    with pytest.raises(ValueError, match="width 4, the checks take 5-dim"):
        catch.append_transform(RobustnessTransform(wide, None))
    catch.close()
    # Without a FrozenEncoder, the embedding must be exactly D wide (no extras to skip).
    goal_env = TransformedEnv(_ToyEnv(), RenameTransform(["goal"], ["embedding"]))
    narrow = AnchorStateCheck.from_anchors(torch.randn(4, 1))
    with pytest.raises(ValueError, match="width 2, the checks take 1-dim"):
        goal_env.append_transform(RobustnessTransform(narrow, None))
    goal_env = TransformedEnv(_ToyEnv(), RenameTransform(["goal"], ["embedding"]))
    goal_env.append_transform(
        RobustnessTransform(AnchorStateCheck.from_anchors(torch.randn(4, 2)), None)
    )
    assert goal_env.reset()["tsc_used_observation"].all()
    with pytest.raises(ValueError, match="give asc, tsc or both"):
        RobustnessTransform(None, None)
    three_d_actions = TemporalStateCheck(MDNRNN(latent_dim=2, action_dim=3, hidden_dim=4))
    with pytest.raises(ValueError, match=r"'control' must have shape \(2, 3\), got \(2, 2\)"):
        TransformedEnv(_ToyEnv(), RenameTransform(["goal"], ["embedding"])).append_transform(
            RobustnessTransform(None, three_d_actions)
        )


def test_make_robustness_loads_artifacts_and_names_missing_paths(tmp_path):
    anchors = torch.randn(5, D, generator=torch.Generator().manual_seed(7))
    anchors_path = save_anchors(tmp_path / "anchors.pt", AnchorStateCheck.from_anchors(anchors))
    memory_path = save_encoder(tmp_path / "memory.pt", _random_memory(5), MEMORY)
    assert make_robustness("none") is None
    t = make_robustness("asc_tsc", anchors_path=anchors_path, memory_path=memory_path, rho=2.0)
    assert t.asc.metric == "l2" and t.tsc.rho == 2.0 and t.tsc.snap is t.asc
    td = _rollout(_env(t), 8)
    # With rho above any cosine every output after a start is a snapped prediction; every
    # output, the first ones included, is an anchor.
    flat = td["embedding"][..., :D].reshape(-1, D)
    assert (torch.cdist(flat, anchors).min(dim=1).values < 1e-6).all()
    assert not td["tsc_used_observation"][:, 1:3].any()  # env 0 restarts at step 3
    t = make_robustness("tsc", memory_path=memory_path, confidence="mse", rho=0.5)
    assert t.asc is None and t.tsc.confidence == "mse"
    with pytest.raises(ValueError, match="robustness.anchors"):
        make_robustness("asc")
    with pytest.raises(ValueError, match="robustness.memory"):
        make_robustness("asc_tsc", anchors_path=anchors_path)
    with pytest.raises(FileNotFoundError, match="robustness.memory"):
        make_robustness("tsc", memory_path=tmp_path / "missing.pt")
    with pytest.raises(ValueError, match="robustness.anchors: .* holds a MDNRNN"):
        make_robustness("asc", anchors_path=memory_path)
    with pytest.raises(ValueError, match="robustness.mode"):
        make_robustness("tsc_only")
