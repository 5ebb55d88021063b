"""Nature-DQN style convolutional encoder for 84x84 game frames."""

import math

import torch
import torch.nn.functional as F
from torch import nn

from navlab.encoders.image import check_image

# (out_channels, kernel, stride, same_padding) per conv layer.
# "nature": Mnih et al. 2015, valid padding: 84 -> 20 -> 9 -> 7.
# "vep": the upstream VEP/RLlib stack; RLlib pads every conv but the last with TF "same"
# padding, so the 11x11 kernel sees the full 11x11 map: 84 -> 21 -> 11 -> 1.
LAYOUTS: dict[str, tuple[tuple[int, int, int, bool], ...]] = {
    "nature": ((32, 8, 4, False), (64, 4, 2, False), (64, 3, 1, False)),
    "vep": ((16, 8, 4, True), (32, 4, 2, True), (256, 11, 1, False)),
}


class SamePad2d(nn.Module):
    """Zero padding with TensorFlow "SAME" semantics for a strided convolution.

    PyTorch's ``padding="same"`` refuses strides > 1; TF pads so that the output is
    ceil(input / stride), putting the odd pixel at the bottom/right.
    """

    def __init__(self, kernel: int, stride: int) -> None:
        super().__init__()
        self.kernel = kernel
        self.stride = stride

    def _amounts(self, n: int) -> tuple[int, int]:
        total = max((math.ceil(n / self.stride) - 1) * self.stride + self.kernel - n, 0)
        return total // 2, total - total // 2

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Pad ``x`` (B, C, H, W) so a following conv outputs ceil(H / stride) rows."""
        top, bottom = self._amounts(x.shape[-2])
        left, right = self._amounts(x.shape[-1])
        return F.pad(x, (left, right, top, bottom))


class NatureCNN(nn.Module):
    """Three conv layers, then Linear -> ReLU to an embedding.

    Input: float images in [0, 1] of shape (B, in_channels, input_size, input_size)
    (stacked frames go along channels); convert uint8 frames with ``to_float_image``.
    Output: (B, embedding_dim), non-negative because of the final ReLU (the Nature-DQN
    hidden layer that the policy or Q head reads).

    Args:
        in_channels: input channels, e.g. 4 stacked greyscale frames.
        embedding_dim: size of the output embedding.
        input_size: side of the square input; the flatten size is measured from it.
        layout: a key of ``LAYOUTS``: "nature" (32-64-64 filters) or "vep" (the upstream
            16-32-256 stack with an 11x11 last kernel, which needs input_size >= 81).
    """

    def __init__(
        self,
        in_channels: int = 4,
        embedding_dim: int = 512,
        input_size: int = 84,
        layout: str = "nature",
    ) -> None:
        super().__init__()
        if layout not in LAYOUTS:
            raise ValueError(
                f"NatureCNN: unknown layout {layout!r}, expected one of {list(LAYOUTS)}"
            )
        self.in_channels = in_channels
        self.input_size = input_size
        layers: list[nn.Module] = []
        channels = in_channels
        for out_channels, kernel, stride, same in LAYOUTS[layout]:
            if same:
                layers.append(SamePad2d(kernel, stride))
            layers += [nn.Conv2d(channels, out_channels, kernel, stride), nn.ReLU()]
            channels = out_channels
        self.trunk = nn.Sequential(*layers, nn.Flatten())
        try:
            with torch.no_grad():
                flat = self.trunk(torch.zeros(1, in_channels, input_size, input_size)).shape[1]
        except RuntimeError as exc:
            raise ValueError(
                f"NatureCNN(layout={layout!r}): input_size {input_size} is too small for its "
                "kernels"
            ) from exc
        self.head = nn.Sequential(nn.Linear(flat, embedding_dim), nn.ReLU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Embed a batch of images.

        Args:
            x: (B, in_channels, input_size, input_size) float in [0, 1].

        Returns:
            (B, embedding_dim) embeddings.
        """
        check_image(x, self.in_channels, "NatureCNN", self.input_size)
        return self.head(self.trunk(x))
