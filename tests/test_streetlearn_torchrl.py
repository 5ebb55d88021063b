"""navlab/StreetLearn-v0 under TorchRL: make_env's specs and views, FrozenEncoder's odometry,
and navlab-pretrain -> navlab-rl on a tiny synthetic city's play data."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import run_cli
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from navlab.encoders import NatureCNN, load_encoder, read_artifact, to_float_image
from navlab.envs.streetlearn import write_city
from navlab.envs.streetlearn.env import StreetLearnEnv
from navlab.envs.streetlearn.play import record_city_play
from navlab.rl import FrozenEncoder, make_env
from navlab.rl.ppo import LAST_CHECKPOINT
from navlab.storage import FrameDataset
from navlab.storage.atomic import sha256_file

CITY = "synthetic_3"
EMBEDDING_DIM = 16
# (T, B) actions: both envs turn both ways and try to move forward.
ACTIONS = torch.tensor([[1, 4], [0, 0], [2, 3], [0, 0], [4, 1]])

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _city_spec(data_dir: Path) -> dict:
    """conf/env/city/synthetic_3.yaml's city in ``data_dir``, min_graph_depth included: a
    dataset opens once per process with one depth, and navlab-rl runs in this process too."""
    dataset = data_dir / "streetlearn" / CITY
    return {"name": CITY, "dataset": str(dataset), "region": None, "min_graph_depth": 0}


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    """synthetic_3 (2 x 2 blocks) where conf/env/city/synthetic_3.yaml looks, and 300 frames of
    its planner play data where data=streetlearn_play looks."""
    root = tmp_path_factory.mktemp("data")
    write_city(root / "streetlearn" / CITY, 3, blocks=(2, 2), pano_size=(64, 32), progress=False)
    spec = _city_spec(root)
    record_city_play(spec, root / "streetlearn_play" / CITY, num_frames=300, progress=False)
    return root


@pytest.fixture(scope="module")
def city(data_dir) -> dict:
    return _city_spec(data_dir)


def _rollout(env, actions: torch.Tensor) -> TensorDict:
    """Plays ``actions`` (T, B) through TorchRL's rollout loop; returns (B, T) data."""
    steps = iter(actions)
    return env.rollout(
        len(actions), lambda td: td.set("action", next(steps)), break_when_any_done=False
    )


def test_make_env_gives_channels_first_views_of_the_gym_env(city):
    env = make_env("navlab/StreetLearn-v0", num_envs=2, seed=0, city=city)
    spec = env.observation_spec
    assert spec["pixels"].shape == (2, 3, 84, 84) and spec["pixels"].dtype == torch.uint8
    assert spec["odometry"].shape == (2, 2) and spec["odometry"].dtype == torch.float32
    assert env.action_spec.n == 5
    check_env_specs(env)
    env.set_seed(0)
    td = _rollout(env, ACTIONS)
    assert td["pixels"].shape == (2, len(ACTIONS), 3, 84, 84)
    for i in range(2):
        # set_seed resets copy i with seed + i; the rollout's reset is that copy's next one.
        ref = StreetLearnEnv(city)
        ref.reset(seed=i)
        obs, _ = ref.reset()
        view = td["pixels"][i, 0].numpy()
        assert view.std() > 0 and np.array_equal(view, obs["pixels"].transpose(2, 0, 1))
        for t, action in enumerate(ACTIONS[:, i]):
            obs, reward, *_ = ref.step(np.int64(action))
            nxt = td["next"][i, t]
            assert np.array_equal(nxt["pixels"].numpy(), obs["pixels"].transpose(2, 0, 1)), t
            assert np.array_equal(nxt["odometry"].numpy(), obs["odometry"]), t
            assert nxt["reward"].item() == reward, t
    env.close()


def test_frozen_encoder_stacks_embeddings_then_the_odometry(city):
    torch.manual_seed(0)
    cnn = NatureCNN(in_channels=3, embedding_dim=EMBEDDING_DIM)
    env = make_env("navlab/StreetLearn-v0", num_envs=2, seed=0, city=city).append_transform(
        FrozenEncoder(cnn, num_stack=2, extra_keys=("odometry",), keep_pixels=True)
    )
    d = EMBEDDING_DIM
    assert env.observation_spec["embedding"].shape == (2, 2 * d + 2)
    td = _rollout(env, ACTIONS)
    with torch.no_grad():
        z, z_next = (
            cnn(to_float_image(p.flatten(0, 1))).view(2, -1, d)
            for p in (td["pixels"], td["next", "pixels"])
        )
    embedding, nxt = td["embedding"], td["next", "embedding"]
    assert embedding.shape == (2, len(ACTIONS), 2 * d + 2)
    # After the reset both slots hold the first view; each step shifts in the new one.
    torch.testing.assert_close(embedding[:, 0, :d], z[:, 0])
    torch.testing.assert_close(embedding[:, 0, d : 2 * d], z[:, 0])
    torch.testing.assert_close(nxt[..., :d], z)
    torch.testing.assert_close(nxt[..., d : 2 * d], z_next)
    assert torch.equal(embedding[..., 2 * d :], td["odometry"])
    assert torch.equal(nxt[..., 2 * d :], td["next", "odometry"])
    assert (td["next", "odometry"] != 0).any()  # some forward move left the source
    env.close()


def _navlab(app: str, data_dir: Path, run_dir: Path, *overrides: str):
    return run_cli(app, f"paths.data_dir={data_dir}", f"hydra.run.dir={run_dir}", *overrides)


@pytest.fixture(scope="module")
def pretrained(data_dir, tmp_path_factory) -> Path:
    """The run directory of navlab-pretrain objective=tcn on synthetic_3's play data."""
    run = tmp_path_factory.mktemp("pretrain")
    out = _navlab(
        "navlab-pretrain",
        data_dir,
        run,
        "objective=tcn",
        "data=streetlearn_play",
        f"data.cities=[{CITY}]",
        "trainer.max_steps=3",
        "data.datamodule.batch_size=8",
        "trainer.enable_progress_bar=false",
        "trainer.log_every_n_steps=1",
        f"encoder.embedding_dim={EMBEDDING_DIM}",
    )
    assert out.returncode == 0, out.stderr[-2000:]
    return run


def test_pretrain_on_city_play_data_writes_an_rgb_encoder(pretrained, data_dir):
    encoder = load_encoder(pretrained / "encoder.pt")
    assert encoder.in_channels == 3
    assert encoder(torch.rand(2, 3, 84, 84)).shape == (2, EMBEDDING_DIM)
    payload = read_artifact(pretrained / "encoder.pt")
    manifest = json.loads((pretrained / "manifest.json").read_text())
    assert payload["config"]["in_channels"] == 3
    assert payload["dataset_hash"] == manifest["inputs"]["dataset"]
    assert manifest["outputs"]["max_steps"] == 3
    # The value probe scored the city's held-out play episodes.
    assert set(manifest["outputs"]["probe"]) == {CITY}
    assert manifest["outputs"]["probe"][CITY]["test_frames"] > 0
    assert len(FrameDataset(data_dir / "streetlearn_play" / CITY)) == 300


def test_navlab_rl_trains_on_the_frozen_embeddings_and_odometry(
    pretrained, data_dir, city, tmp_path
):
    run = tmp_path / "rl"
    artifact = pretrained / "encoder.pt"
    out = _navlab(
        "navlab-rl",
        data_dir,
        run,
        "env=streetlearn",
        f"env/city={CITY}",
        f"encoder.artifact={artifact}",
        "env.num_envs=2",
        "env.kwargs.max_steps=12",
        "ppo.total_frames=64",
        "ppo.frames_per_batch=32",
        "ppo.minibatch_size=16",
        "ppo.epochs=1",
        "ppo.eval_every=64",
        "ppo.eval_episodes=2",
        "ppo.eval_max_steps=20",
    )
    assert out.returncode == 0, out.stderr[-2000:]
    with open(run / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["frames"]) for r in rows] == [32, 64]
    # No episode can reach the goal within 12 steps, so each is cut at step 12: every env ends
    # one in steps 1-16 (at 12) and one in steps 17-32 (at 24).
    task = StreetLearnEnv(city)
    for seed in range(8):
        task.reset(seed=seed)
        assert len(task.graph.shortest_path(task.node, task.goal)) - 1 > 12
    assert [int(r["train/episodes"]) for r in rows] == [2, 2]
    assert all(0.0 <= float(r["train/episode_reward"]) <= 15.0 for r in rows)
    assert rows[-1]["eval/episodes"] == "2"
    # The policy reads 4 stacked embeddings and the 2 odometry values; 5 actions.
    policy = torch.load(run / LAST_CHECKPOINT, weights_only=True)["policy"]
    # env.head_hidden=512: [4 embeddings, odometry] -> 512 -> the 5 action logits.
    assert policy["module.0.module.0.weight"].shape == (512, 4 * EMBEDDING_DIM + 2)
    assert policy["module.0.module.2.weight"].shape == (5, 512)
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["inputs"] == {"encoder": sha256_file(artifact)}


def test_navlab_rl_e2e_trains_an_encoder_on_colour_stacks_and_the_odometry(data_dir, tmp_path):
    run = tmp_path / "rl"
    out = _navlab(
        "navlab-rl",
        data_dir,
        run,
        "env=streetlearn",
        f"env/city={CITY}",
        "encoder=e2e",
        "encoder.arch.embedding_dim=16",
        "env.num_envs=2",
        "env.embedding_stack=2",
        "env.kwargs.max_steps=12",
        "ppo.total_frames=32",
        "ppo.frames_per_batch=32",
        "ppo.minibatch_size=16",
        "ppo.epochs=1",
        "ppo.eval_every=0",
    )
    assert out.returncode == 0, out.stderr[-2000:]
    state = torch.load(run / LAST_CHECKPOINT, weights_only=True)
    # The trunk embeds 2 RGB views (3 channels each) and appends the odometry.
    e2e = state["e2e"]
    assert e2e["channels_per_frame"] == 3 and e2e["extra_keys"] == ["odometry"]
    assert e2e["encoder"]["in_channels"] == 3 and e2e["num_stack"] == 2
    assert state["policy"]["module.0.module.1.module.0.weight"].shape == (512, 2 * 16 + 2)
