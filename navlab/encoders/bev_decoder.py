"""Decoder from an embedding to bird's-eye-view occupancy logits."""

from typing import Any

import torch
from torch import nn

_START = 4  # side of the first feature map; each transposed conv doubles it
_MIN_CHANNELS = 32


class BEVDecoder(nn.Module):
    """[Linear to a latent ->] Linear -> (base_channels, 4, 4) -> stride-2 transposed convs.

    Channels halve at every upsampling step (never below 32); the last step outputs
    ``out_channels`` logits with no activation, for a BCE-with-logits reconstruction loss.
    With ``latent_dim``, a linear layer first maps the embedding to a latent code (a VAE's
    posterior mean), and :meth:`decode` decodes latent codes (a VAE's samples) directly.

    Args:
        embedding_dim: size of the input embedding.
        bev_size: side of the square BEV output; a power of two >= 8.
        out_channels: BEV channels (1 for a binary road map).
        base_channels: channels of the 4x4 map the linear layer produces.
        latent_dim: size of the latent code between the embedding and the decoder; None
            decodes the embedding itself.

    Raises:
        ValueError: ``bev_size`` is not a power of two >= 8.
    """

    def __init__(
        self,
        embedding_dim: int = 512,
        bev_size: int = 64,
        out_channels: int = 1,
        base_channels: int = 256,
        latent_dim: int | None = None,
    ) -> None:
        super().__init__()
        if bev_size < 2 * _START or bev_size & (bev_size - 1):
            raise ValueError(f"BEVDecoder: bev_size must be a power of two >= 8, got {bev_size}")
        self.embedding_dim, self.latent_dim = embedding_dim, latent_dim
        self._args = {
            "embedding_dim": embedding_dim,
            "bev_size": bev_size,
            "out_channels": out_channels,
            "base_channels": base_channels,
            "latent_dim": latent_dim,
        }
        code = embedding_dim if latent_dim is None else latent_dim
        self.to_latent = nn.Identity() if latent_dim is None else nn.Linear(embedding_dim, code)
        self.project = nn.Sequential(
            nn.Linear(code, base_channels * _START * _START),
            nn.ReLU(),
            nn.Unflatten(1, (base_channels, _START, _START)),
        )
        steps = (bev_size // _START).bit_length() - 1
        layers: list[nn.Module] = []
        channels = base_channels
        for step in range(steps):
            last = step == steps - 1
            out = out_channels if last else max(channels // 2, _MIN_CHANNELS)
            # kernel 4, stride 2, padding 1 doubles the side exactly.
            layers.append(nn.ConvTranspose2d(channels, out, 4, stride=2, padding=1))
            if not last:
                layers.append(nn.ReLU())
            channels = out
        self.upsample = nn.Sequential(*layers)

    @property
    def config(self) -> dict[str, Any]:
        """The plain config that rebuilds this decoder (for ``save_encoder``)."""
        return {"_target_": f"{type(self).__module__}.{type(self).__qualname__}", **self._args}

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """Decode embeddings to BEV logits.

        Args:
            z: (B, embedding_dim) embeddings.

        Returns:
            (B, out_channels, bev_size, bev_size) logits.
        """
        _check_width(z, self.embedding_dim, "input")
        return self.decode(self.to_latent(z))

    def decode(self, code: torch.Tensor) -> torch.Tensor:
        """Decode latent codes (the embedding itself when ``latent_dim`` is None) to BEV logits.

        Args:
            code: (B, latent_dim or embedding_dim) codes.

        Returns:
            (B, out_channels, bev_size, bev_size) logits.
        """
        _check_width(
            code, self.embedding_dim if self.latent_dim is None else self.latent_dim, "code"
        )
        return self.upsample(self.project(code))


def _check_width(x: torch.Tensor, width: int, what: str) -> None:
    if x.ndim != 2 or x.shape[1] != width:
        raise ValueError(f"BEVDecoder: expected {what} of shape (B, {width}), got {tuple(x.shape)}")
