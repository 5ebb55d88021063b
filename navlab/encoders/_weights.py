"""Reading weights files and fitting state dicts, with one-line errors.

Shared by ``ResNetEncoder`` (ImageNet weights) and the encoder artifacts so both report a
bad file the same way.
"""

from collections.abc import Mapping
from pathlib import Path

import torch
from torch import nn


def read_weights_file(path: Path, map_location: str | torch.device = "cpu") -> object:
    """Load ``path`` with ``torch.load(weights_only=True)``.

    Args:
        path: the file.
        map_location: where tensors are placed.

    Returns:
        The unpickled object.

    Raises:
        FileNotFoundError: ``path`` is not a file.
        ValueError: torch.load failed (truncated, corrupt, or holds objects other than
            tensors and plain containers).
    """
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:
        # The PyTorch messages run to paragraphs; the type says enough to tell a truncated
        # zip from a refused pickle.
        raise ValueError(
            f"{path}: not readable by torch.load(weights_only=True) (truncated, corrupt or not "
            f"a weights-only PyTorch file; {type(exc).__name__})"
        ) from None


def _first(keys: list[str], what: str) -> str:
    more = f" (and {len(keys) - 1} more)" if len(keys) > 1 else ""
    return f"{what} key {keys[0]!r}{more}"


def state_dict_mismatch(module: nn.Module, state_dict: object) -> str | None:
    """Summarise why ``state_dict`` would not load strictly into ``module``.

    Args:
        module: the module to load into.
        state_dict: the candidate state dict.

    Returns:
        One line naming the first problem (wrong shape, missing or unexpected keys, a
        value that is not a tensor), or None when it fits.
    """
    if not isinstance(state_dict, Mapping):
        return f"expected a state dict (names -> tensors), got {type(state_dict).__name__}"
    own = module.state_dict()
    for key, expected in own.items():
        got = state_dict.get(key)
        if key in state_dict and not isinstance(got, torch.Tensor):
            return f"{key}: expected a tensor, got {type(got).__name__}"
        if isinstance(got, torch.Tensor) and got.shape != expected.shape:
            return f"{key}: expected shape {list(expected.shape)}, got {list(got.shape)}"
    missing = [key for key in own if key not in state_dict]
    if missing:
        return _first(missing, "missing")
    unexpected = [str(key) for key in state_dict if key not in own]
    if unexpected:
        return _first(unexpected, "unexpected")
    return None
