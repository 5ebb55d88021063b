import pytest
import torch
from conftest import CONF, group_options
from hydra.errors import ConfigCompositionException
from hydra.utils import instantiate
from omegaconf import OmegaConf

GROUPS = ["encoder", "objective", "loss", "data", "trainer", "logger", "experiment"]


def test_every_group_has_options():
    for group in GROUPS + ["hydra"]:
        assert group_options(group), group


@pytest.mark.parametrize("name", group_options("experiment"))
def test_every_experiment_composes_and_resolves(compose_cfg, name):
    cfg = compose_cfg("pretrain", [f"experiment={name}"])
    OmegaConf.to_container(cfg, resolve=True)
    text = (CONF / "experiment" / f"{name}.yaml").read_text()
    # Presets hold only differences, merged at the top: never a whole group node restated.
    assert text.startswith("# @package _global_")
    base = compose_cfg("pretrain")
    assert cfg != base


# Published encoders take RGB only (navlab/encoders/published.py).
RGB_ONLY = {"clip_rn50", "r3m", "mvp", "vc1"}


# encoder=artifact loads an earlier run's encoder.pt (tests/test_bev_pipeline.py).
@pytest.mark.parametrize("name", [n for n in group_options("encoder") if n != "artifact"])
def test_every_encoder_instantiates_with_data_channels(compose_cfg, name):
    rgb = ["data=streetlearn_play"] if name in RGB_ONLY else []
    cfg = compose_cfg("pretrain", [f"encoder={name}", *rgb])
    encoder = instantiate(cfg.encoder)
    assert cfg.encoder.in_channels == cfg.data.channels
    x = torch.rand(2, cfg.encoder.in_channels, 84, 84)
    assert encoder(x).shape == (2, cfg.encoder.embedding_dim)


# The BEV world model's objectives read data=fpv_bev's columns; mdn_rnn trains the memory model.
BEV_OBJECTIVES = {"bev_cr", "vae", "bev_classifier", "bev_decoder"}
FRAME_OBJECTIVES = [name for name in group_options("objective") if name != "mdn_rnn"]


@pytest.mark.parametrize("name", FRAME_OBJECTIVES)
def test_every_objective_scores_a_batch_its_sampler_draws(compose_cfg, name):
    import numpy as np

    from navlab.encoders import NatureCNN
    from navlab.samplers import PlayIndex

    bev = ["data=fpv_bev"] if name in BEV_OBJECTIVES else []
    cfg = compose_cfg("pretrain", [f"objective={name}", *bev])
    reward = (np.arange(200) % 9 == 0).astype(np.float32)
    index = PlayIndex.from_episodes([0, 60, 120], [60, 120, 200], task=[0, 1, 1], reward=reward)
    sampler = instantiate(cfg.objective.sampler)(index)
    drawn = sampler.sample(np.random.default_rng(0), 4)
    assert set(sampler.frame_keys) <= set(drawn)
    g = torch.Generator().manual_seed(0)
    channels = cfg.data.channels if bev else 1
    batch = {
        k: torch.randint(0, 256, (4, channels, 84, 84), generator=g, dtype=torch.uint8)
        if k in sampler.frame_keys
        else torch.from_numpy(np.asarray(v))
        for k, v in drawn.items()
    }
    size = cfg.data.get("bev_size")
    fake_columns = {
        "bev": lambda: torch.randint(0, 2, (4, 1, size, size), generator=g, dtype=torch.uint8),
        "road_class": lambda: torch.randint(0, 6, (4,), generator=g),
    }
    for key, (column, frame_key) in cfg.objective.get("columns", {}).items():
        assert frame_key in sampler.frame_keys
        batch[key] = fake_columns[column]()
    encoder = NatureCNN(in_channels=channels, embedding_dim=cfg.encoder.embedding_dim)
    terms = instantiate(cfg.objective.criterion)(encoder, batch)
    assert torch.isfinite(terms["loss"])


def test_the_memory_objective_builds_the_upstream_mdn_rnn(compose_cfg):
    cfg = compose_cfg(
        "pretrain", ["objective=mdn_rnn", "data=embedded_sequences", "data.encoder_artifact=e.pt"]
    )
    memory = instantiate(cfg.objective.memory, latent_dim=32)
    assert (memory.latent_dim, memory.action_dim, memory.hidden_dim) == (32, 2, 256)
    assert memory.num_gaussians == 5


@pytest.mark.parametrize("name", group_options("data"))
def test_every_data_option_has_a_builder_and_loadable_ones_a_datamodule(compose_cfg, name):
    from navlab.cli import DATA_BUILDERS

    # Embedded sequences are embedded by an encoder the user names.
    needs = ["data.encoder_artifact=encoder.pt"] if name == "embedded_sequences" else []
    built = compose_cfg("data", [f"data={name}", *needs])
    assert name in DATA_BUILDERS
    if "datamodule" not in built.data:  # a generator or converter: navlab-pretrain reads no such
        return
    cfg = compose_cfg("pretrain", [f"data={name}", *needs])
    dm = instantiate(cfg.data.datamodule)
    assert dm.batch_size == cfg.data.datamodule.batch_size
    assert built.data.root == cfg.data.root


@pytest.mark.parametrize("name", group_options("trainer"))
def test_every_trainer_instantiates(compose_cfg, name, tmp_path):
    cfg = compose_cfg("pretrain", [f"trainer={name}"])
    node = OmegaConf.to_container(cfg.trainer, resolve=True)
    if node["accelerator"] != "cpu" and not torch.cuda.is_available():
        # The GPU options are real configs; on a CPU machine build them on the CPU instead.
        node.update(accelerator="cpu", devices=1, precision="32-true", strategy="auto")
    trainer = instantiate(node, default_root_dir=str(tmp_path), logger=False)
    assert trainer.max_epochs == cfg.trainer.max_epochs


@pytest.mark.parametrize("name", group_options("logger"))
def test_every_logger_instantiates_and_csv_is_always_on(compose_cfg, name, monkeypatch):
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    cfg = compose_cfg("pretrain", [f"logger={name}"])
    assert "csv" in cfg.logger
    loggers = {k: instantiate(v) for k, v in cfg.logger.items()}
    if "wandb" in loggers:
        assert loggers["wandb"]._offline


def test_run_and_sweep_dirs_follow_the_layout():
    hydra_cfg = OmegaConf.to_container(OmegaConf.load(CONF / "hydra" / "default.yaml"))
    assert hydra_cfg["run"]["dir"].startswith("outputs/${task_name}/${now:")
    assert hydra_cfg["sweep"]["subdir"] == "${hydra.job.num}_${hydra.job.override_dirname}"


@pytest.mark.parametrize("root", ["rl", "pretrain"])
def test_cluster_and_local_launchers_compose_from_overrides(root):
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    slurm = [
        "hydra/launcher=submitit_slurm",
        "hydra.launcher.partition=gpu",
        "hydra.launcher.gpus_per_node=4",
        "hydra.launcher.timeout_min=720",
        "hydra.launcher.nodes=2",
    ]
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        launcher = compose(root, overrides=slurm, return_hydra_config=True).hydra.launcher
        local = compose(root, ["hydra/launcher=joblib"], return_hydra_config=True).hydra.launcher
    assert launcher._target_.endswith("submitit_launcher.SlurmLauncher")
    assert (launcher.partition, launcher.gpus_per_node, launcher.timeout_min) == ("gpu", 4, 720)
    assert launcher.nodes == 2
    assert local._target_.endswith("joblib_launcher.JoblibLauncher") and local.n_jobs == -1


def test_unknown_option_is_rejected(compose_cfg):
    with pytest.raises(ConfigCompositionException, match="objective"):
        compose_cfg("pretrain", ["objective=no_such_objective"])


@pytest.mark.parametrize("name", group_options("loss"))
@pytest.mark.parametrize("objective", ["tcn", "vep", "som", "tcn_plus"])
def test_every_loss_applies_to_the_metric_objectives(compose_cfg, name, objective):
    cfg = compose_cfg("pretrain", [f"objective={objective}", f"loss={name}"])
    criterion = instantiate(cfg.objective.criterion)
    assert criterion.loss == name
    z = torch.randn(3, 4, 8)
    assert torch.isfinite(criterion.score(*z, group=torch.tensor([0, 0, 1, 1])))


@pytest.mark.parametrize("ppo", group_options("ppo"))
@pytest.mark.parametrize("env", group_options("env"))
def test_every_rl_env_and_ppo_option_composes_into_sizes(compose_cfg, env, ppo):
    from navlab.rl.ppo import derive_sizes, ppo_config

    cfg = compose_cfg("rl", [f"env={env}", f"ppo={ppo}", "encoder.artifact=enc.pt"])
    hyper = ppo_config(OmegaConf.to_container(cfg.ppo, resolve=True))
    sizes = derive_sizes(hyper, cfg.env.num_envs)
    assert sizes.total_frames >= hyper.frames_per_batch
