"""A TorchRL transform that turns pixel observations into stacked frozen-encoder embeddings."""

from __future__ import annotations

import os
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.data import Composite, Unbounded
from torchrl.envs import EnvBase, Transform

from navlab.encoders import load_encoder, to_float_image


def _module_device(module: nn.Module) -> torch.device:
    for tensor in (*module.parameters(), *module.buffers()):
        return tensor.device
    return torch.device("cpu")


class FrozenEncoder(Transform):
    """Embeds ``pixels`` with a frozen encoder and keeps the last ``num_stack`` embeddings.

    Each step embeds every env's new frame in one batched forward under
    ``torch.inference_mode`` and appends it to a per-env stack, oldest first. A reset fills
    the stack of each env being reset (all, or those in the ``_reset`` mask) with ``num_stack``
    copies of its new first embedding and leaves the others alone. The output is
    ``embedding`` = (*batch, num_stack * D) followed by the ``extra_keys`` vectors.

    The stack lives in the transform (like the env's own emulator state), so the transform
    follows one env stepped in order; it is never modified in place, so embeddings already
    handed out (e.g. stored in a rollout) never change.

    Args:
        encoder: an image encoder taking (N, C, H, W) float in [0, 1] and returning (N, D),
            or the path of an encoder artifact (``navlab.encoders.load_encoder``). A module
            is frozen in place (``requires_grad_(False)``, eval mode, kept in eval by
            ``train()``).
        num_stack: embeddings stacked per env (k).
        in_key: the uint8 (*batch, C, H, W) pixel observation.
        out_key: the float32 output.
        extra_keys: (*batch, d) observation vectors concatenated after the stack, in order
            (e.g. ``("odometry",)``).
        keep_pixels: keep ``in_key`` in the output; by default it is dropped so rollouts
            store embeddings, not images.
        device: where the encoder runs (a path loads onto it, a module is moved to it);
            None keeps a module where it is and loads artifacts on the CPU.
    """

    def __init__(
        self,
        encoder: nn.Module | str | os.PathLike,
        *,
        num_stack: int = 4,
        in_key: str = "pixels",
        out_key: str = "embedding",
        extra_keys: Sequence[str] = (),
        keep_pixels: bool = False,
        device: str | torch.device | None = None,
    ) -> None:
        if num_stack < 1:
            raise ValueError(f"FrozenEncoder: num_stack must be >= 1, got {num_stack}")
        if isinstance(encoder, str | os.PathLike):
            encoder = load_encoder(encoder, map_location=device or "cpu")
        elif device is not None:
            encoder = encoder.to(device)
        super().__init__(in_keys=[in_key, *extra_keys], out_keys=[out_key])
        self.encoder = encoder.requires_grad_(False).eval()
        self.num_stack = num_stack
        self.in_key = in_key
        self.out_key = out_key
        self.extra_keys = tuple(extra_keys)
        self.keep_pixels = keep_pixels
        self._stack: torch.Tensor | None = None  # (*batch, k, D)

    def train(self, mode: bool = True) -> FrozenEncoder:
        """Sets the mode of the transform; the encoder stays in eval mode (frozen BN stats)."""
        super().train(mode)
        self.encoder.eval()
        return self

    def set_container(self, container: Transform | EnvBase) -> None:
        """Attaches the transform and, once an env is known, checks its pixels fit the encoder."""
        super().set_container(container)
        parent = self.parent
        if parent is not None:
            self.transform_observation_spec(parent.observation_spec.clone())

    def _embed(self, pixels: torch.Tensor) -> torch.Tensor:
        """Embeds (N, C, H, W) uint8 frames into (N, D) float32 on the frames' device."""
        with torch.inference_mode():
            z = self.encoder(to_float_image(pixels.to(_module_device(self.encoder))))
        # Only functional ops (cat, repeat, index_put into a normal tensor) touch ``z`` from
        # here on, so what leaves the transform is a normal tensor that autograd accepts.
        return z.to(pixels.device, torch.float32)

    def _check_frame(self, frame: tuple[int, ...], device: torch.device) -> int:
        """Raises one clear line unless the encoder takes ``frame`` (C, H, W); returns D."""
        channels = getattr(self.encoder, "in_channels", None)
        size = getattr(self.encoder, "input_size", None)
        side = "H, W" if size is None else f"{size}, {size}"
        if channels is not None and (
            len(frame) != 3
            or frame[0] != channels
            or (size is not None and tuple(frame[1:]) != (size, size))
        ):
            raise ValueError(
                f"FrozenEncoder: encoder expects ({channels}, {side}) frames, env gives "
                f"{self.in_key} of shape {frame}"
            )
        try:
            z = self._embed(torch.zeros((1, *frame), dtype=torch.uint8, device=device))
        except (RuntimeError, ValueError, TypeError) as exc:
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise ValueError(
                f"FrozenEncoder: encoder {type(self.encoder).__name__} cannot embed "
                f"{self.in_key} of shape {frame}: {reason}"
            ) from None
        if z.ndim != 2:
            raise ValueError(
                f"FrozenEncoder: encoder must return (N, D) embeddings, got {tuple(z.shape)} "
                f"for {self.in_key} of shape {frame}"
            )
        return z.shape[1]

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        """Adds ``out_key`` (*batch, k * D + extras) and, unless ``keep_pixels``, drops pixels."""
        keys = list(observation_spec.keys())
        missing = [k for k in (self.in_key, *self.extra_keys) if k not in keys]
        if missing:
            raise KeyError(f"FrozenEncoder: the env has no observation {missing} (it has {keys})")
        pixels = observation_spec[self.in_key]
        batch, frame = pixels.shape[:-3], tuple(pixels.shape[-3:])
        width = self.num_stack * self._check_frame(frame, pixels.device)
        for key in self.extra_keys:
            shape = observation_spec[key].shape
            if len(shape) != len(batch) + 1 or shape[:-1] != batch:
                raise ValueError(
                    f"FrozenEncoder: extra key {key!r} must have shape (*batch, d) with batch "
                    f"{tuple(batch)}, got {tuple(shape)}"
                )
            width += shape[-1]
        observation_spec[self.out_key] = Unbounded(
            shape=(*batch, width), dtype=torch.float32, device=pixels.device
        )
        if not self.keep_pixels:
            del observation_spec[self.in_key]
        return observation_spec

    def _output(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes the stack (and extras) into ``tensordict``, which holds this step's pixels."""
        parts = [self._stack.flatten(-2)]
        parts += [tensordict.get(key).to(torch.float32) for key in self.extra_keys]
        tensordict.set(self.out_key, torch.cat(parts, dim=-1))
        if not self.keep_pixels:
            del tensordict[self.in_key]
        return tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        pixels = tensordict_reset.get(self.in_key)  # (*batch, C, H, W)
        batch = pixels.shape[:-3]
        flat = pixels.reshape(-1, *pixels.shape[-3:])
        reset = tensordict.get("_reset", None)
        if reset is None or self._stack is None or self._stack.shape[:-2] != batch:
            stack = self._embed(flat)[:, None].repeat(1, self.num_stack, 1)
        else:
            mask = reset.reshape(-1).to(pixels.device)  # (*batch, 1) -> (N,)
            stack = self._stack.reshape(flat.shape[0], self.num_stack, -1).clone()
            stack[mask] = self._embed(flat[mask])[:, None]
        self._stack = stack.reshape(*batch, self.num_stack, -1)
        return self._output(tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        if self._stack is None:
            raise RuntimeError("FrozenEncoder: the env was stepped before its first reset")
        pixels = next_tensordict.get(self.in_key)  # (*batch, C, H, W)
        z = self._embed(pixels.reshape(-1, *pixels.shape[-3:]))
        z = z.reshape(*pixels.shape[:-3], 1, -1)
        self._stack = torch.cat([self._stack[..., 1:, :], z], dim=-2)
        return self._output(next_tensordict)

    def advance(self, pixels: torch.Tensor, reset: torch.Tensor) -> TensorDictBase:
        """Feeds one step of ``pixels`` from outside an env, exactly as the env hooks would.

        The stacks shift by one embedding; then the envs flagged in ``reset`` (all of them
        on the first call) start a fresh stack of ``num_stack`` copies, as after an env reset.

        Args:
            pixels: (N, C, H, W) this step's observations.
            reset: (N,) bool, the observation starts an episode.

        Returns:
            A tensordict of batch size (N,) holding ``out_key`` (N, num_stack * D).
        """

        def frames() -> TensorDict:
            return TensorDict({self.in_key: pixels}, batch_size=pixels.shape[:1])

        out = None if self._stack is None else self._step(TensorDict(), frames())
        if out is None or reset.any():
            mask = TensorDict({"_reset": reset[:, None]}, batch_size=pixels.shape[:1])
            out = self._reset(mask, frames())
        return out
