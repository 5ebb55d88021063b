"""Decoder from an embedding to bird's-eye-view occupancy logits."""

import torch
from torch import nn

_START = 4  # side of the first feature map; each transposed conv doubles it
_MIN_CHANNELS = 32


class BEVDecoder(nn.Module):
    """Linear -> (base_channels, 4, 4) -> stride-2 transposed convs up to bev_size.

    Channels halve at every upsampling step (never below 32); the last step outputs
    ``out_channels`` logits with no activation, for a BCE-with-logits reconstruction loss.

    Args:
        embedding_dim: size of the input embedding.
        bev_size: side of the square BEV output; a power of two >= 8.
        out_channels: BEV channels (1 for a binary road map).
        base_channels: channels of the 4x4 map the linear layer produces.

    Raises:
        ValueError: ``bev_size`` is not a power of two >= 8.
    """

    def __init__(
        self,
        embedding_dim: int = 512,
        bev_size: int = 64,
        out_channels: int = 1,
        base_channels: int = 256,
    ) -> None:
        super().__init__()
        if bev_size < 2 * _START or bev_size & (bev_size - 1):
            raise ValueError(f"BEVDecoder: bev_size must be a power of two >= 8, got {bev_size}")
        self.embedding_dim = embedding_dim
        self.project = nn.Sequential(
            nn.Linear(embedding_dim, base_channels * _START * _START),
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

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """Decode embeddings to BEV logits.

        Args:
            z: (B, embedding_dim) embeddings.

        Returns:
            (B, out_channels, bev_size, bev_size) logits.
        """
        if z.ndim != 2 or z.shape[1] != self.embedding_dim:
            raise ValueError(
                f"BEVDecoder: expected input of shape (B, {self.embedding_dim}), "
                f"got {tuple(z.shape)}"
            )
        return self.upsample(self.project(z))
