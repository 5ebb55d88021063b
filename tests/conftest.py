"""Tests compose the real root configs (conf/) with tiny overrides."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import DictConfig, open_dict

CONF = Path(__file__).resolve().parent.parent / "conf"


def group_options(group: str) -> list[str]:
    """The option names of a config group: the file names are the registry."""
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


@pytest.fixture
def compose_cfg(tmp_path):
    """compose_cfg(root, overrides) -> the composed config, with paths under tmp_path."""

    def _compose(root: str, overrides: list[str] | None = None) -> DictConfig:
        GlobalHydra.instance().clear()
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            data_dir = f"paths.data_dir={tmp_path / 'data'}"
            cfg = compose(root, overrides=[data_dir, *(overrides or [])])
        with open_dict(cfg):
            cfg.paths.output_dir = str(tmp_path / "run")
        return cfg

    yield _compose
    GlobalHydra.instance().clear()
