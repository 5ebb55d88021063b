"""Encoder artifacts: weights plus the resolved config that rebuilds the module.

An artifact is one ``torch.save`` file holding only tensors and plain containers, so it
loads with ``torch.load(weights_only=True)``::

    {"format": "navlab.encoder/1", "config": {"_target_": ..., **kwargs},
     "state_dict": {...}, "dataset_hash": str | None, "metadata": {...}}

Loading instantiates ``config`` with Hydra. Because that runs the constructor named in the
file, every ``_target_`` in the config must name a ``torch.nn.Module`` subclass; anything
else (``os.system``, ``subprocess.Popen``) is refused before it is called.

Constructor arguments listed in an encoder class's ``WEIGHT_INIT_ARGS`` only choose initial
weights (``ResNetEncoder.weights_path``); the stored state dict replaces those weights, so
the rebuild passes None for them and the artifact loads without the original file.
"""

import importlib
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, ListConfig, OmegaConf
from torch import nn

from navlab.encoders._weights import read_weights_file, state_dict_mismatch
from navlab.storage.atomic import atomic_open

ARTIFACT_FORMAT = "navlab.encoder/1"


class ArtifactError(ValueError):
    """An encoder artifact is missing, unreadable, or does not rebuild its encoder."""


def _plain(value: Any, where: str) -> Any:
    """Copy ``value`` into builtin str/int/float/bool/None/list/dict, or raise naming ``where``."""
    if isinstance(value, DictConfig | ListConfig):
        value = OmegaConf.to_container(value, resolve=True)
    if value is None:
        return None
    # Builtin types only: numpy scalars subclass float but weights_only loading refuses them.
    for kind in (bool, int, float, str):
        if isinstance(value, kind):
            return kind(value)
    if isinstance(value, Mapping):
        out = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise ValueError(f"{where}: key {key!r} is not a string")
            out[key] = _plain(item, f"{where}.{key}")
        return out
    if isinstance(value, list | tuple):
        return [_plain(item, f"{where}[{i}]") for i, item in enumerate(value)]
    raise ValueError(
        f"{where}: a {type(value).__name__} cannot be stored "
        "(only str, int, float, bool, None, lists and dicts)"
    )


def _targets(node: Any) -> Iterator[Any]:
    """Yield every ``_target_`` value in a plain config tree."""
    if isinstance(node, dict):
        if "_target_" in node:
            yield node["_target_"]
        for item in node.values():
            yield from _targets(item)
    elif isinstance(node, list):
        for item in node:
            yield from _targets(item)


def _module_class(target: Any) -> type[nn.Module]:
    """Import the class a dotted ``_target_`` names; it must subclass nn.Module."""
    if not isinstance(target, str) or "." not in target:
        raise ValueError(f"_target_ {target!r} is not a dotted class path")
    parts = target.split(".")
    for split in range(len(parts) - 1, 0, -1):
        try:
            obj: Any = importlib.import_module(".".join(parts[:split]))
        except ImportError:
            continue
        for name in parts[split:]:
            obj = getattr(obj, name, None)
        if isinstance(obj, type) and issubclass(obj, nn.Module):
            return obj
        if obj is None:
            break
        raise ValueError(f"_target_ {target!r} is not a torch.nn.Module subclass")
    raise ValueError(f"unknown encoder target {target!r}")


def _describe(config: Mapping[str, Any]) -> str:
    args = ", ".join(f"{k}={v!r}" for k, v in config.items() if not k.startswith("_"))
    return f"{config['_target_']}({args})"


def save_encoder(
    path: str | os.PathLike,
    encoder: nn.Module,
    config: Mapping[str, Any],
    *,
    dataset_hash: str | None = None,
    metadata: Mapping[str, Any] | None = None,
) -> Path:
    """Write an encoder artifact atomically (temporary file in the same folder, then rename).

    Args:
        path: destination file; missing parent folders are created.
        encoder: the module to store (its state dict is copied to CPU).
        config: the resolved Hydra node that built ``encoder`` (a dict or DictConfig with
            ``_target_`` naming ``type(encoder)``); stored as plain containers.
        dataset_hash: hash of the pretraining dataset, for provenance.
        metadata: extra plain values (objective, steps, code version, ...).

    Returns:
        The artifact path.

    Raises:
        ValueError: ``config`` holds values that cannot be stored, or its ``_target_`` does
            not name the encoder's class.
    """
    path = Path(path)
    plain_config = _plain(config, "config")
    if not isinstance(plain_config, dict) or "_target_" not in plain_config:
        raise ValueError(f"save_encoder({path}): config must be a mapping with a '_target_'")
    try:
        cls = _module_class(plain_config["_target_"])
    except ValueError as exc:
        raise ValueError(f"save_encoder({path}): {exc}") from None
    if type(encoder) is not cls:
        raise ValueError(
            f"save_encoder({path}): config _target_ {plain_config['_target_']!r} builds "
            f"{cls.__qualname__}, but the encoder is a {type(encoder).__qualname__}"
        )
    if dataset_hash is not None and not isinstance(dataset_hash, str):
        raise ValueError(f"save_encoder({path}): dataset_hash must be a str or None")
    payload = {
        "format": ARTIFACT_FORMAT,
        "config": plain_config,
        "state_dict": {k: v.detach().cpu() for k, v in encoder.state_dict().items()},
        "dataset_hash": dataset_hash,
        "metadata": _plain(dict(metadata or {}), "metadata"),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "wb") as f:
        torch.save(payload, f)
    return path


def read_artifact(
    path: str | os.PathLike, *, map_location: str | torch.device = "cpu"
) -> dict[str, Any]:
    """Read and check an artifact without building the encoder.

    Args:
        path: the artifact file.
        map_location: where the state dict's tensors are placed.

    Returns:
        The payload: format, config, state_dict, dataset_hash, metadata.

    Raises:
        ArtifactError: the file is missing, unreadable, or not a navlab encoder artifact.
    """
    path = Path(path)
    try:
        payload = read_weights_file(path, map_location)
    except (FileNotFoundError, ValueError) as exc:
        raise ArtifactError(str(exc)) from None
    found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
    if found != ARTIFACT_FORMAT:
        raise ArtifactError(
            f"{path}: not a navlab encoder artifact (format {found!r}, "
            f"expected {ARTIFACT_FORMAT!r})"
        )
    config = payload.get("config")
    if not isinstance(config, dict) or "_target_" not in config:
        raise ArtifactError(f"{path}: artifact config has no '_target_'")
    if not isinstance(payload.get("state_dict"), dict):
        raise ArtifactError(f"{path}: artifact has no state_dict")
    return payload


def load_encoder(path: str | os.PathLike, *, map_location: str | torch.device = "cpu") -> nn.Module:
    """Rebuild an encoder from its artifact, frozen and in eval mode.

    Args:
        path: the artifact file.
        map_location: device for the returned module.

    Returns:
        The encoder, with ``requires_grad`` False on every parameter.

    Raises:
        ArtifactError: the file is missing or unreadable, names an unknown or non-module
            target, or holds weights that do not fit the rebuilt encoder.
    """
    path = Path(path)
    payload = read_artifact(path, map_location=map_location)
    config = payload["config"]
    try:
        classes = [_module_class(target) for target in _targets(config)]
    except ValueError as exc:
        raise ArtifactError(f"{path}: {exc}") from None
    build = {**config, **dict.fromkeys(getattr(classes[0], "WEIGHT_INIT_ARGS", ()))}
    try:
        encoder = instantiate(build, _convert_="all")
    except Exception as exc:
        cause = exc.__cause__ or exc
        reason = str(cause).splitlines()[0] if str(cause) else ""
        raise ArtifactError(
            f"{path}: cannot build {_describe(config)}: {type(cause).__name__}: {reason}"
        ) from None
    mismatch = state_dict_mismatch(encoder, payload["state_dict"])
    if mismatch is not None:
        raise ArtifactError(f"{path}: weights do not fit {_describe(config)}: {mismatch}")
    encoder.load_state_dict(payload["state_dict"])
    encoder.requires_grad_(False)
    return encoder.to(map_location).eval()
