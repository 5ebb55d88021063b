"""Heads that combine an image embedding with other per-step inputs."""

import torch
from torch import nn


class OdometryHead(nn.Module):
    """concat(embedding, odometry) -> Linear -> ReLU.

    The navigation encoder of the thesis appends the agent's 2-d odometry (offset from the
    start) to the image embedding and maps 514 -> 512. The ReLU is navlab's choice: the
    policy on top is a single linear layer, and without a non-linearity this head and the
    policy would collapse into one linear map of the concatenation, adding nothing.

    Args:
        embedding_dim: size of the image embedding.
        odometry_dim: size of the odometry vector.
        out_dim: size of the output embedding.
    """

    def __init__(self, embedding_dim: int = 512, odometry_dim: int = 2, out_dim: int = 512) -> None:
        super().__init__()
        self.embedding_dim = embedding_dim
        self.odometry_dim = odometry_dim
        self.fc = nn.Sequential(nn.Linear(embedding_dim + odometry_dim, out_dim), nn.ReLU())

    def forward(self, embedding: torch.Tensor, odometry: torch.Tensor) -> torch.Tensor:
        """Fuse an embedding with odometry.

        Args:
            embedding: (B, embedding_dim) image embeddings.
            odometry: (B, odometry_dim) normalised odometry.

        Returns:
            (B, out_dim) fused embeddings.
        """
        expected = (embedding.shape[0], self.odometry_dim)
        if (
            embedding.ndim != 2
            or embedding.shape[1] != self.embedding_dim
            or tuple(odometry.shape) != expected
        ):
            raise ValueError(
                f"OdometryHead: expected embedding (B, {self.embedding_dim}) and odometry "
                f"(B, {self.odometry_dim}), got {tuple(embedding.shape)} and "
                f"{tuple(odometry.shape)}"
            )
        return self.fc(torch.cat([embedding, odometry], dim=1))
