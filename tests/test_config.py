import pytest
import torch
from conftest import CONF, group_options
from hydra.errors import ConfigCompositionException
from hydra.utils import instantiate
from omegaconf import OmegaConf

GROUPS = ["encoder", "objective", "data", "trainer", "logger", "experiment"]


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


@pytest.mark.parametrize("name", group_options("encoder"))
def test_every_encoder_instantiates_with_data_channels(compose_cfg, name):
    cfg = compose_cfg("pretrain", [f"encoder={name}"])
    encoder = instantiate(cfg.encoder)
    assert cfg.encoder.in_channels == cfg.data.datamodule.frame_stack
    x = torch.rand(2, cfg.encoder.in_channels, 84, 84)
    assert encoder(x).shape == (2, cfg.encoder.embedding_dim)


@pytest.mark.parametrize("name", group_options("objective"))
def test_every_objective_builds_sampler_and_criterion(compose_cfg, name):
    import numpy as np

    cfg = compose_cfg("pretrain", [f"objective={name}"])
    from navlab.samplers import PlayIndex

    index = PlayIndex.from_episodes([0, 40], [40, 100], reward=np.arange(100) % 7 == 0)
    sampler = instantiate(cfg.objective.sampler)(index)
    batch = sampler.sample(np.random.default_rng(0), 4)
    criterion = instantiate(cfg.objective.criterion)
    z = {k: torch.randn(4, 8) for k in batch}
    assert set(z) == {"anchor", "positive", "negative"}
    assert torch.isfinite(criterion.score(z["anchor"], z["positive"], z["negative"]))


@pytest.mark.parametrize("name", group_options("data"))
def test_every_data_option_builds_its_datamodule(compose_cfg, name):
    cfg = compose_cfg("pretrain", [f"data={name}"])
    dm = instantiate(cfg.data.datamodule)
    assert dm.batch_size == cfg.data.datamodule.batch_size
    # The recording root composes too.
    assert compose_cfg("data", [f"data={name}"]).data.root == cfg.data.root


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


def test_unknown_option_is_rejected(compose_cfg):
    with pytest.raises(ConfigCompositionException, match="objective"):
        compose_cfg("pretrain", ["objective=no_such_objective"])
