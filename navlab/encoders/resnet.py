"""ResNet-18/50 encoders built from torchvision, never downloading weights."""

from pathlib import Path
from typing import ClassVar

import torch
from torch import nn
from torchvision.models import resnet18, resnet50

from navlab.encoders._weights import read_weights_file, state_dict_mismatch
from navlab.encoders.image import check_image

_BUILDERS = {18: resnet18, 50: resnet50}
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def adapt_conv1(conv: nn.Conv2d, in_channels: int, pretrained: bool) -> nn.Conv2d:
    """Build a replacement for an RGB stem convolution that takes ``in_channels`` channels.

    Pretrained RGB filters are averaged over colour and repeated on every new channel,
    scaled by 3 / in_channels: an input whose channels are all equal to one grey image then
    gives exactly the response the RGB filters give to that grey image, so the frozen
    ImageNet BatchNorm statistics after conv1 still apply. Without pretrained filters the
    new weight gets torchvision's ResNet init (Kaiming normal, fan-out), whose scale does not
    depend on the input channels.

    Args:
        conv: the RGB conv1 (3 input channels).
        in_channels: channels of the new convolution.
        pretrained: whether ``conv`` holds loaded weights worth keeping.

    Returns:
        A new bias-free Conv2d with the same kernel, stride and padding.
    """
    new = nn.Conv2d(
        in_channels, conv.out_channels, conv.kernel_size, conv.stride, conv.padding, bias=False
    )
    with torch.no_grad():
        if pretrained:
            grey = conv.weight.mean(dim=1, keepdim=True)  # (out, 1, k, k)
            new.weight.copy_(grey.repeat(1, in_channels, 1, 1) * (3.0 / in_channels))
        else:
            nn.init.kaiming_normal_(new.weight, mode="fan_out", nonlinearity="relu")
    return new


class ResNetEncoder(nn.Module):
    """torchvision ResNet with its classifier replaced by a linear embedding layer.

    Input: float images in [0, 1] of shape (B, in_channels, H, W), any H, W (the network
    pools adaptively; it downsamples by 32). Output: (B, embedding_dim), no activation.

    Args:
        depth: 18 or 50.
        in_channels: input channels; anything but 3 replaces conv1 (see ``adapt_conv1``).
        embedding_dim: size of the output embedding.
        weights_path: a local torchvision ImageNet state dict (.pth) for the RGB network,
            loaded before conv1 and fc are replaced; None keeps the random init.
        normalize: subtract the ImageNet mean and divide by its std inside the module (for
            in_channels != 3, the colour-averaged mean 0.449 and std 0.226 on every channel,
            matching the averaged conv1 filters).

    Raises:
        ValueError: unknown depth, or a weights file that torch.load cannot read or whose
            state dict does not fit torchvision's resnet{depth}.
        FileNotFoundError: ``weights_path`` does not exist.
    """

    # Arguments that only pick initial weights; artifact loading passes None for them.
    WEIGHT_INIT_ARGS: ClassVar[tuple[str, ...]] = ("weights_path",)

    def __init__(
        self,
        depth: int = 18,
        in_channels: int = 3,
        embedding_dim: int = 512,
        weights_path: str | None = None,
        normalize: bool = True,
    ) -> None:
        super().__init__()
        if depth not in _BUILDERS:
            raise ValueError(f"ResNetEncoder: depth must be one of {list(_BUILDERS)}, got {depth}")
        net = _BUILDERS[depth](weights=None)
        if weights_path is not None:
            path = Path(weights_path)
            state_dict = read_weights_file(path)
            mismatch = state_dict_mismatch(net, state_dict)
            if mismatch is not None:
                raise ValueError(
                    f"{path}: weights do not fit torchvision resnet{depth}: {mismatch}"
                )
            net.load_state_dict(state_dict)
        if in_channels != 3:
            net.conv1 = adapt_conv1(net.conv1, in_channels, pretrained=weights_path is not None)
        net.fc = nn.Linear(net.fc.in_features, embedding_dim)
        self.net = net
        self.in_channels = in_channels
        self.normalize = normalize
        mean, std = torch.tensor(IMAGENET_MEAN), torch.tensor(IMAGENET_STD)
        if in_channels != 3:
            mean, std = mean.mean().repeat(in_channels), std.mean().repeat(in_channels)
        # Not persistent: they follow from the constructor arguments, so artifacts and
        # ImageNet files need not carry them.
        self.register_buffer("mean", mean.view(1, -1, 1, 1), persistent=False)
        self.register_buffer("std", std.view(1, -1, 1, 1), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Embed a batch of images.

        Args:
            x: (B, in_channels, H, W) float in [0, 1].

        Returns:
            (B, embedding_dim) embeddings.
        """
        check_image(x, self.in_channels, "ResNetEncoder")
        if self.normalize:
            x = (x - self.mean) / self.std
        return self.net(x)
