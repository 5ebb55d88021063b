"""Image tensor conventions shared by the image encoders."""

import torch


def to_float_image(x: torch.Tensor) -> torch.Tensor:
    """Convert stored frames to the float range the encoders take.

    Datasets and environments keep frames as uint8 to save memory; the encoders take float
    images in [0, 1]. Float input is returned unchanged, so callers may apply this helper
    unconditionally.

    Args:
        x: (..., C, H, W) uint8 in [0, 255] or a floating tensor already in [0, 1].

    Returns:
        (..., C, H, W) float32 (or the input's floating dtype) tensor in [0, 1].

    Raises:
        TypeError: ``x`` is neither uint8 nor floating point.
    """
    if x.dtype == torch.uint8:
        return x.float().div_(255.0)
    if x.is_floating_point():
        return x
    raise TypeError(f"to_float_image: expected a uint8 or floating tensor, got dtype {x.dtype}")


def check_image(x: torch.Tensor, in_channels: int, who: str, size: int | None = None) -> None:
    """Raise one clear error when ``x`` is not a float (B, in_channels, H, W) batch.

    Args:
        x: the encoder input.
        in_channels: channel count the encoder was built for.
        who: encoder name for the message.
        size: required H == W, or None when the encoder takes any spatial size.

    Raises:
        TypeError: ``x`` is not floating point (uint8 frames must go through to_float_image).
        ValueError: ``x`` is not 4-d with ``in_channels`` channels (and ``size`` x ``size``).
    """
    if not x.is_floating_point():
        raise TypeError(
            f"{who}: expected a float image in [0, 1], got dtype {x.dtype}; "
            "convert frames with navlab.encoders.to_float_image"
        )
    spatial = "H, W" if size is None else f"{size}, {size}"
    if (
        x.ndim != 4
        or x.shape[1] != in_channels
        or (size is not None and tuple(x.shape[2:]) != (size, size))
    ):
        raise ValueError(
            f"{who}: expected input of shape (B, {in_channels}, {spatial}), got {tuple(x.shape)}"
        )
