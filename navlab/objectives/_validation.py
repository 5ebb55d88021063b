"""Argument checks shared by the objectives; every error names the function and argument."""

from __future__ import annotations

import torch


def require_ndim(fn: str, name: str, tensor: torch.Tensor, ndim: int, layout: str) -> None:
    """Raise unless ``tensor`` has exactly ``ndim`` dimensions.

    Args:
        fn: Name of the calling loss function, used in the message.
        name: Name of the argument being checked.
        tensor: The argument.
        ndim: Required number of dimensions.
        layout: Human-readable expected layout, e.g. ``"(B, D)"``.

    Raises:
        ValueError: If the number of dimensions differs.
    """
    if tensor.ndim != ndim:
        raise ValueError(f"{fn}: {name} must have shape {layout}, got shape {tuple(tensor.shape)}")


def require_same_shape(fn: str, **tensors: torch.Tensor) -> None:
    """Raise unless all keyword tensors share one shape.

    Args:
        fn: Name of the calling loss function, used in the message.
        **tensors: Argument name -> tensor.

    Raises:
        ValueError: If any two shapes differ.
    """
    shapes = {name: tuple(t.shape) for name, t in tensors.items()}
    if len(set(shapes.values())) > 1:
        listed = ", ".join(f"{name} {shape}" for name, shape in shapes.items())
        raise ValueError(f"{fn}: expected equal shapes, got {listed}")


def require_positive(fn: str, name: str, value: float) -> None:
    """Raise unless ``value`` is strictly positive.

    Args:
        fn: Name of the calling loss function, used in the message.
        name: Name of the argument being checked.
        value: The argument.

    Raises:
        ValueError: If ``value <= 0``.
    """
    if not value > 0:
        raise ValueError(f"{fn}: {name} must be > 0, got {value}")
