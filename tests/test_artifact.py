"""Encoder artifacts: round trip, atomic writes, and each ArtifactError path."""

from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from torchvision.models import resnet18

import navlab.encoders.artifact as artifact_module
from navlab.encoders import (
    ARTIFACT_FORMAT,
    ArtifactError,
    NatureCNN,
    ResNetEncoder,
    load_encoder,
    read_artifact,
    save_encoder,
)

NATURE = {"_target_": "navlab.encoders.NatureCNN", "in_channels": 4, "embedding_dim": 32}


@pytest.fixture
def batch() -> torch.Tensor:
    return torch.rand(3, 4, 84, 84, generator=torch.Generator().manual_seed(0))


def saved_nature(path: Path) -> tuple[Path, NatureCNN]:
    torch.manual_seed(1)
    encoder = NatureCNN(in_channels=4, embedding_dim=32)
    save_encoder(path, encoder, NATURE, dataset_hash="abc123", metadata={"objective": "vep"})
    return path, encoder


def error_for(path: Path) -> str:
    with pytest.raises(ArtifactError) as info:
        load_encoder(path)
    message = str(info.value)
    assert str(path) in message
    assert "\n" not in message
    return message


def test_round_trip_gives_the_same_embedding_and_a_frozen_module(tmp_path: Path, batch):
    path, encoder = saved_nature(tmp_path / "encoder.pt")
    with torch.no_grad():
        before = encoder(batch)
    loaded = load_encoder(path)
    assert type(loaded) is NatureCNN
    assert not loaded.training
    assert all(not p.requires_grad for p in loaded.parameters())
    with torch.no_grad():
        assert torch.equal(loaded(batch), before)


def test_file_is_plain_weights_only_data(tmp_path: Path):
    path, encoder = saved_nature(tmp_path / "encoder.pt")
    raw = torch.load(path, weights_only=True)
    assert raw["format"] == ARTIFACT_FORMAT
    assert raw["config"] == NATURE and type(raw["config"]) is dict
    assert raw["dataset_hash"] == "abc123"
    assert raw["metadata"] == {"objective": "vep"}
    assert raw["state_dict"].keys() == encoder.state_dict().keys()
    info = read_artifact(path)
    assert (info["config"], info["dataset_hash"], info["metadata"]) == (
        NATURE,
        "abc123",
        {"objective": "vep"},
    )


def test_omegaconf_config_is_stored_resolved_and_plain(tmp_path: Path):
    root = OmegaConf.create(
        {"dim": 16, "encoder": {"_target_": "navlab.encoders.NatureCNN", "embedding_dim": "${dim}"}}
    )
    encoder = NatureCNN(embedding_dim=16)
    save_encoder(tmp_path / "e.pt", encoder, root.encoder, metadata={"lr": np.float64(1e-4)})
    raw = torch.load(tmp_path / "e.pt", weights_only=True)
    assert raw["config"] == {"_target_": "navlab.encoders.NatureCNN", "embedding_dim": 16}
    assert type(raw["metadata"]["lr"]) is float
    assert load_encoder(tmp_path / "e.pt").head[0].out_features == 16


def test_resnet_artifact_does_not_need_the_imagenet_file(tmp_path: Path):
    weights = tmp_path / "imagenet.pth"
    torch.save(resnet18(weights=None).state_dict(), weights)
    config = {
        "_target_": "navlab.encoders.ResNetEncoder",
        "depth": 18,
        "in_channels": 4,
        "embedding_dim": 32,
        "weights_path": str(weights),
        "normalize": True,
    }
    encoder = ResNetEncoder(**{k: v for k, v in config.items() if k != "_target_"}).eval()
    save_encoder(tmp_path / "resnet.pt", encoder, config)
    weights.unlink()
    x = torch.rand(2, 4, 32, 32)
    loaded = load_encoder(tmp_path / "resnet.pt")
    with torch.no_grad():
        assert torch.equal(loaded(x), encoder(x))
    assert read_artifact(tmp_path / "resnet.pt")["config"]["weights_path"] == str(weights)


def test_save_is_atomic(tmp_path: Path, batch, monkeypatch: pytest.MonkeyPatch):
    path, encoder = saved_nature(tmp_path / "encoder.pt")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["encoder.pt"]

    def crash(obj, f):
        f.write(b"half a file")
        raise OSError("disk full")

    monkeypatch.setattr(artifact_module.torch, "save", crash)
    with pytest.raises(OSError, match="disk full"):
        save_encoder(path, NatureCNN(in_channels=4, embedding_dim=32), NATURE)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["encoder.pt"]
    monkeypatch.undo()
    with torch.no_grad():
        assert torch.equal(load_encoder(path)(batch), encoder(batch))


def test_save_creates_parent_folders(tmp_path: Path):
    path = save_encoder(
        tmp_path / "a" / "b" / "e.pt", NatureCNN(), {"_target_": NATURE["_target_"]}
    )
    assert path == tmp_path / "a" / "b" / "e.pt" and path.is_file()


def test_save_rejects_configs_that_cannot_rebuild_or_be_stored(tmp_path: Path):
    encoder = NatureCNN()
    path = tmp_path / "e.pt"
    with pytest.raises(ValueError, match="builds ResNetEncoder, but the encoder is a NatureCNN"):
        save_encoder(path, encoder, {"_target_": "navlab.encoders.ResNetEncoder"})
    with pytest.raises(ValueError, match="unknown encoder target 'navlab.encoders.Missing'"):
        save_encoder(path, encoder, {"_target_": "navlab.encoders.Missing"})
    with pytest.raises(ValueError, match="config.embedding_dim: a int64 cannot be stored"):
        save_encoder(path, encoder, {**NATURE, "embedding_dim": np.int64(32)})
    with pytest.raises(ValueError, match=r"metadata.sizes\[1\]: a object cannot be stored"):
        save_encoder(path, encoder, NATURE, metadata={"sizes": [1, object()]})
    with pytest.raises(ValueError, match="mapping with a '_target_'"):
        save_encoder(path, encoder, {"in_channels": 4})
    assert not list(tmp_path.iterdir())


def test_missing_file(tmp_path: Path):
    assert "no such file" in error_for(tmp_path / "absent.pt")


def test_truncated_file(tmp_path: Path):
    path, _ = saved_nature(tmp_path / "encoder.pt")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    assert "not readable by torch.load(weights_only=True)" in error_for(path)
    with pytest.raises(ArtifactError):
        read_artifact(path)


def test_plain_state_dict_is_not_an_artifact(tmp_path: Path):
    path = tmp_path / "weights.pth"
    torch.save(NatureCNN().state_dict(), path)
    message = error_for(path)
    assert "not a navlab encoder artifact (format None, expected 'navlab.encoder/1')" in message


def test_weights_from_another_encoder_shape(tmp_path: Path):
    path = tmp_path / "encoder.pt"
    claimed = {"_target_": "navlab.encoders.NatureCNN", "in_channels": 4, "embedding_dim": 512}
    save_encoder(path, NatureCNN(embedding_dim=256), claimed)
    assert error_for(path) == (
        f"{path}: weights do not fit navlab.encoders.NatureCNN(in_channels=4, "
        "embedding_dim=512): head.0.weight: expected shape [512, 3136], got [256, 3136]"
    )


def rewrite_config(path: Path, **changes) -> None:
    payload = read_artifact(path)
    payload["config"] = {**payload["config"], **changes}
    torch.save(payload, path)


def test_unknown_target(tmp_path: Path):
    path, _ = saved_nature(tmp_path / "encoder.pt")
    rewrite_config(path, _target_="navlab.encoders.Gone")
    assert error_for(path).endswith("unknown encoder target 'navlab.encoders.Gone'")
    rewrite_config(path, _target_="nomodule.anywhere.Thing")
    assert error_for(path).endswith("unknown encoder target 'nomodule.anywhere.Thing'")


def test_target_that_is_not_a_module_is_never_called(tmp_path: Path, monkeypatch):
    calls = []
    monkeypatch.setattr("os.getcwd", lambda *a, **k: calls.append(a))
    path, _ = saved_nature(tmp_path / "encoder.pt")
    rewrite_config(path, _target_="os.getcwd")
    assert "is not a torch.nn.Module subclass" in error_for(path)
    assert calls == []


def test_constructor_rejecting_the_config(tmp_path: Path):
    path, _ = saved_nature(tmp_path / "encoder.pt")
    rewrite_config(path, layout="dqn")
    message = error_for(path)
    assert "cannot build navlab.encoders.NatureCNN(" in message
    assert "ValueError: NatureCNN: unknown layout 'dqn'" in message
