"""Published visual encoders the thesis compares with, loaded from local checkpoints.

CLIP-RN50 (Radford et al. 2021), R3M (Nair et al. 2022), MVP (Xiao et al. 2022; Radosavovic
et al. 2022) and VC-1 (Majumdar et al. 2023) are rebuilt here in plain PyTorch with the module
names of the upstream code, so the upstream checkpoint files load with strict key checking.
Nothing is downloaded: ``checkpoint`` is a path the user gives (``encoder.checkpoint`` in the
config), and ``checkpoint=None`` keeps a random initialisation (tests, random baselines, and
artifacts, whose stored weights replace it).

Every encoder takes float RGB images in [0, 1] of shape (B, 3, H, W) like the other navlab
encoders, resizes them inside the module to the resolution the network was trained at (shorter
side to that size, bilinear, then a centre crop to a square; navlab frames are 84 x 84), applies
its own colour normalisation, and returns (B, embedding_dim) embeddings. The ImageNet evaluation
crop (resize to 256, crop 224) is not applied: navlab frames are already framed, and cropping
would cut the edges of an 84 x 84 view.
"""

import logging
import warnings
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import ClassVar, NamedTuple

import torch
import torch.nn.functional as F
from torch import nn
from torchvision.models import resnet50

from navlab.encoders._weights import read_weights_file, state_dict_mismatch
from navlab.encoders.image import check_image
from navlab.encoders.resnet import IMAGENET_MEAN, IMAGENET_STD

log = logging.getLogger(__name__)

CHECKPOINT_KEY = "encoder.checkpoint"
# CLIP's own preprocessing statistics (openai/CLIP clip/clip.py _transform).
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)
# Containers the upstream files wrap their state dict in: R3M {"r3m": ...}, MAE/MVP/VC-1
# {"model": ...}, Lightning and many others {"state_dict": ...}.
_WRAPPERS = ("r3m", "model", "state_dict")


# --- checkpoints -------------------------------------------------------------------------


def _is_torchscript_archive(path: Path) -> bool:
    """Whether ``path`` is a TorchScript zip (it has the record torch.load looks for)."""
    if not zipfile.is_zipfile(path):
        return False
    with zipfile.ZipFile(path) as archive:
        return any(name.endswith("/constants.pkl") for name in archive.namelist())


def read_checkpoint(checkpoint: str, who: str) -> object:
    """Read a local checkpoint file: a ``torch.save`` file or a TorchScript archive.

    A ``torch.save`` file is read with ``torch.load(weights_only=True)``. A TorchScript archive
    (OpenAI's released RN50.pt is one; ``torch.load(weights_only=True)`` refuses them, telling
    them apart by the ``constants.pkl`` record checked here) is opened with
    ``torch.jit.load(map_location="cpu")`` and its ``state_dict()`` taken; TorchScript
    deserialisation runs no pickled Python.

    Args:
        checkpoint: the file path.
        who: encoder name for the messages.

    Returns:
        The loaded object (a state dict or a dict wrapping one, when the file is right).

    Raises:
        FileNotFoundError: the file does not exist; the message names the path and the config
            key that sets it.
        ValueError: the file cannot be read (a ``torch.save`` file with pickled Python objects
            besides tensors, such as training arguments, must be re-saved with only its state
            dict).
    """
    path = Path(checkpoint).expanduser()
    if not path.is_file():
        raise FileNotFoundError(
            f"{who}: checkpoint {path} does not exist (set {CHECKPOINT_KEY} to a local copy of "
            "the published file; nothing is downloaded)"
        )
    if not _is_torchscript_archive(path):
        return read_weights_file(path)
    with warnings.catch_warnings():
        # torch.jit is deprecated, but the published file is in that format.
        warnings.simplefilter("ignore", FutureWarning)
        try:
            return torch.jit.load(str(path), map_location="cpu").state_dict()
        except Exception as exc:
            raise ValueError(
                f"{path}: TorchScript archive that torch.jit.load cannot read "
                f"({type(exc).__name__})"
            ) from None


def upstream_state_dict(
    raw: Mapping, prefix: str | None = None, drop: tuple[str, ...] = ()
) -> dict[str, object]:
    """Bring an upstream checkpoint's state dict to the key layout of one navlab trunk.

    Unwraps ``{"r3m" | "model" | "state_dict": ...}`` containers, removes the ``module.``
    prefix that (Distributed)DataParallel adds, then, when some keys start with ``prefix``,
    keeps only those and strips it (the other keys belong to parts of the upstream model the
    encoder does not use: CLIP's text tower, R3M's language head). Keys containing any
    string of ``drop`` are removed.

    Args:
        raw: the mapping read from the file.
        prefix: the trunk's name inside the upstream model ("visual.", "convnet."), or None.
        drop: substrings of keys to discard (MAE's "decoder" and "mask_token").

    Returns:
        The state dict (values are not checked here; ``state_dict_mismatch`` does that).
    """
    for wrapper in _WRAPPERS:
        if isinstance(raw.get(wrapper), Mapping):
            return upstream_state_dict(raw[wrapper], prefix, drop)
    state = {str(k).removeprefix("module."): v for k, v in raw.items()}
    if prefix is not None and any(k.startswith(prefix) for k in state):
        state = {k.removeprefix(prefix): v for k, v in state.items() if k.startswith(prefix)}
    return {k: v for k, v in state.items() if not any(d in k for d in drop)}


def read_upstream_state(
    checkpoint: str | None, who: str, prefix: str | None = None, drop: tuple[str, ...] = ()
) -> dict[str, object] | None:
    """Read ``checkpoint`` into a state dict in the trunk's layout, or warn that it is random.

    Called before the trunk is built, so a wrong path fails before a large network is
    allocated.

    Args:
        checkpoint: the file, or None for the random initialisation.
        who: encoder name for the messages.
        prefix: see ``upstream_state_dict``.
        drop: see ``upstream_state_dict``.

    Returns:
        The state dict, or None when ``checkpoint`` is None.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file cannot be read or holds no state dict.
    """
    if checkpoint is None:
        log.warning(
            "%s: no checkpoint (%s is null): the weights are random unless a state dict is "
            "loaded afterwards (an artifact's, for instance)",
            who,
            CHECKPOINT_KEY,
        )
        return None
    raw = read_checkpoint(checkpoint, who)
    if not isinstance(raw, Mapping):
        raise ValueError(
            f"{checkpoint}: expected a state dict (names -> tensors), got {type(raw).__name__}"
        )
    return upstream_state_dict(raw, prefix, drop)


def load_upstream_state(
    trunk: nn.Module, state: dict[str, object] | None, checkpoint: str | None, who: str
) -> None:
    """Load ``state`` (from ``read_upstream_state``) into ``trunk`` with strict key checking.

    Args:
        trunk: the module the keys must match.
        state: the state dict, or None to keep the random initialisation.
        checkpoint: the file it came from, for the message.
        who: encoder name for the message.

    Raises:
        ValueError: keys or shapes do not fit ``trunk``; the message also shows the first keys
            of the file, which tell a wrong model or prefix apart.
    """
    if state is None:
        return
    mismatch = state_dict_mismatch(trunk, state)
    if mismatch is not None:
        head = ", ".join(repr(k) for k in list(state)[:3]) or "none"
        raise ValueError(
            f"{checkpoint}: weights do not fit {who}: {mismatch}; the file's keys begin {head}"
        )
    trunk.load_state_dict(state)


# --- shared input handling -----------------------------------------------------------------


def _check_arguments(who: str, in_channels: int, embedding_dim: int | None, native: int) -> None:
    if in_channels != 3:
        raise ValueError(
            f"{who}: in_channels must be 3 (the published weights take RGB images), got "
            f"{in_channels}; use RGB data (encoder.in_channels follows data.channels)"
        )
    if embedding_dim is not None and embedding_dim != native:
        raise ValueError(
            f"{who}: embedding_dim must be {native} (the published network's output), got "
            f"{embedding_dim}"
        )


def resize_center(x: torch.Tensor, size: int) -> torch.Tensor:
    """Resize the shorter side to ``size`` (bilinear, antialiased) and centre-crop a square.

    Args:
        x: (B, C, H, W) float images.
        size: output side.

    Returns:
        (B, C, size, size); ``x`` itself when it already has that size.
    """
    h, w = x.shape[-2:]
    if (h, w) == (size, size):
        return x
    # Long side as torchvision's Resize(int) computes it (floor), so crops agree with it.
    new_h, new_w = (size, int(size * w / h)) if h <= w else (int(size * h / w), size)
    x = F.interpolate(x, size=(new_h, new_w), mode="bilinear", align_corners=False, antialias=True)
    top, left = int(round((new_h - size) / 2)), int(round((new_w - size) / 2))
    return x[..., top : top + size, left : left + size]


class _Preprocess(nn.Module):
    """Check, resize and colour-normalise a float RGB batch in [0, 1]."""

    def __init__(
        self,
        who: str,
        size: int | None,
        mean: tuple[float, ...],
        std: tuple[float, ...],
        normalize: bool,
    ) -> None:
        super().__init__()
        self.who, self.size, self.normalize = who, size, normalize
        # Not persistent: fixed by the published model, so neither checkpoints nor artifacts
        # carry them.
        self.register_buffer("mean", torch.tensor(mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(std).view(1, 3, 1, 1), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Forward pass.

        Args:
            x: (B, 3, H, W) float in [0, 1].

        Returns:
            (B, 3, size, size) network input.
        """
        check_image(x, 3, self.who)
        if self.size is not None:
            x = resize_center(x, self.size)
        if self.normalize:
            x = (x - self.mean) / self.std
        return x


# --- CLIP-RN50 -----------------------------------------------------------------------------


class CLIPBottleneck(nn.Module):
    """CLIP's bottleneck: every conv has stride 1. A stride-s block downsamples by s x s
    average pooling instead (anti-aliasing): between its 3x3 and last 1x1 conv, and in its
    shortcut before the 1x1 projection."""

    expansion = 4

    def __init__(self, inplanes: int, planes: int, stride: int = 1) -> None:
        super().__init__()
        out = planes * self.expansion
        self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.avgpool = nn.AvgPool2d(stride) if stride > 1 else nn.Identity()
        self.conv3 = nn.Conv2d(planes, out, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(out)
        self.downsample: nn.Sequential | None = None
        if stride > 1 or inplanes != out:
            # Upstream names the pool "-1" so the conv and BN keep torchvision's "0" and "1".
            self.downsample = nn.Sequential()
            self.downsample.add_module("-1", nn.AvgPool2d(stride))
            self.downsample.add_module("0", nn.Conv2d(inplanes, out, 1, bias=False))
            self.downsample.add_module("1", nn.BatchNorm2d(out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Forward pass.

        Args:
            x: (B, inplanes, H, W).

        Returns:
            (B, 4 * planes, H / stride, W / stride).
        """
        out = F.relu(self.bn1(self.conv1(x)))
        out = F.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(self.avgpool(out)))
        identity = x if self.downsample is None else self.downsample(x)
        return F.relu(out + identity)


class AttentionPool2d(nn.Module):
    """CLIP's attention pooling: the mean feature, with a learned positional embedding added to
    it and to every grid cell, attends (multi-head) over [mean, cells]; the output is that one
    query's attended value through ``c_proj``.

    Args:
        grid: side of the feature grid the positional embedding is for (7 for 224 input).
        dim: feature channels.
        heads: attention heads.
        output_dim: size of the pooled output.
    """

    def __init__(self, grid: int, dim: int, heads: int, output_dim: int) -> None:
        super().__init__()
        self.positional_embedding = nn.Parameter(torch.randn(grid * grid + 1, dim) / dim**0.5)
        self.k_proj = nn.Linear(dim, dim)
        self.q_proj = nn.Linear(dim, dim)
        self.v_proj = nn.Linear(dim, dim)
        self.c_proj = nn.Linear(dim, output_dim)
        self.heads = heads

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Forward pass.

        Args:
            x: (B, dim, grid, grid).

        Returns:
            (B, output_dim).
        """
        b, c = x.shape[:2]
        tokens = x.flatten(2).transpose(1, 2)  # (B, HW, C)
        tokens = torch.cat([tokens.mean(dim=1, keepdim=True), tokens], dim=1)
        tokens = tokens + self.positional_embedding  # (B, HW + 1, C)

        def split(t: torch.Tensor) -> torch.Tensor:  # (B, L, C) -> (B, heads, L, C / heads)
            return t.unflatten(-1, (self.heads, c // self.heads)).transpose(1, 2)

        # Only the mean token's output is used, so only it needs to query.
        q = split(self.q_proj(tokens[:, :1]))
        k, v = split(self.k_proj(tokens)), split(self.v_proj(tokens))
        pooled = F.scaled_dot_product_attention(q, k, v)  # (B, heads, 1, C / heads)
        return self.c_proj(pooled.transpose(1, 2).reshape(b, c))


class ModifiedResNet(nn.Module):
    """CLIP's image tower for the ResNet models (``visual`` in a CLIP state dict).

    Three 3x3 stem convolutions and a 2x2 average pool instead of torchvision's 7x7 conv and
    max pool, anti-aliased strided bottlenecks, and attention pooling instead of global
    average pooling.

    Args:
        output_dim: size of the attention pool's output (1024 for RN50).
        layers: bottlenecks per stage ((3, 4, 6, 3) for RN50).
        heads: attention heads (width * 32 / 64: 32 for RN50).
        input_resolution: input side the positional embedding is for (224).
        width: stem width (64).
    """

    def __init__(
        self,
        output_dim: int = 1024,
        layers: tuple[int, int, int, int] = (3, 4, 6, 3),
        heads: int = 32,
        input_resolution: int = 224,
        width: int = 64,
    ) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(3, width // 2, 3, stride=2, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(width // 2)
        self.conv2 = nn.Conv2d(width // 2, width // 2, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(width // 2)
        self.conv3 = nn.Conv2d(width // 2, width, 3, padding=1, bias=False)
        self.bn3 = nn.BatchNorm2d(width)
        self.avgpool = nn.AvgPool2d(2)
        inplanes = width
        for i, blocks in enumerate(layers):
            planes = width * 2**i
            stage = [CLIPBottleneck(inplanes, planes, stride=1 if i == 0 else 2)]
            inplanes = planes * CLIPBottleneck.expansion
            stage += [CLIPBottleneck(inplanes, planes) for _ in range(1, blocks)]
            self.add_module(f"layer{i + 1}", nn.Sequential(*stage))
        self.attnpool = AttentionPool2d(input_resolution // 32, width * 32, heads, output_dim)
        self._init_like_clip()

    def _init_like_clip(self) -> None:
        """CLIP's initialisation: attention projections N(0, dim^-1/2), and every bottleneck's
        last BN scale zero, so each residual branch starts as the identity."""
        std = self.attnpool.c_proj.in_features**-0.5
        for proj in (self.attnpool.q_proj, self.attnpool.k_proj, self.attnpool.v_proj):
            nn.init.normal_(proj.weight, std=std)
        nn.init.normal_(self.attnpool.c_proj.weight, std=std)
        for module in self.modules():
            if isinstance(module, CLIPBottleneck):
                nn.init.zeros_(module.bn3.weight)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Forward pass.

        Args:
            x: (B, 3, R, R) normalised, R = input_resolution.

        Returns:
            (B, output_dim).
        """
        for conv, bn in ((self.conv1, self.bn1), (self.conv2, self.bn2), (self.conv3, self.bn3)):
            x = F.relu(bn(conv(x)))
        x = self.avgpool(x)
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return self.attnpool(x)


class CLIPResNetEncoder(nn.Module):
    """CLIP-RN50's image encoder (Radford et al. 2021): (B, 3, H, W) in [0, 1] -> (B, 1024).

    The output is CLIP's image embedding (the attention pool's output, before CLIP's
    L2 normalisation), with no extra projection. Input is resized to 224 x 224 inside the
    module (see the module docstring) so the attention pool's 7 x 7 positional embedding is
    used as trained, rather than interpolated to a smaller grid; then normalised with CLIP's
    mean and std.

    Checkpoints (``checkpoint``): OpenAI's released ``RN50.pt`` (a TorchScript archive of the
    whole fp16 CLIP model; loaded with ``torch.jit.load`` after ``torch.load(weights_only=True)``
    refuses it), or a ``torch.save`` state dict of the whole CLIP model (keys ``visual.*``; the
    text tower's keys are ignored) or of the image tower alone (keys without the prefix).
    fp16 weights are cast to float32.

    Args:
        in_channels: must be 3 (present because navlab-pretrain sets it from the data).
        embedding_dim: None or 1024 (present for configs whose heads read it).
        checkpoint: a local CLIP checkpoint, or None for CLIP's random initialisation.
        normalize: apply CLIP's colour normalisation inside the module.

    Raises:
        FileNotFoundError: ``checkpoint`` does not exist.
        ValueError: in_channels != 3, embedding_dim != 1024, or a checkpoint that cannot be
            read or does not fit CLIP's RN50 image tower.
    """

    # Arguments that only pick initial weights; artifact loading passes None for them.
    WEIGHT_INIT_ARGS: ClassVar[tuple[str, ...]] = ("checkpoint",)
    INPUT_RESOLUTION = 224
    EMBEDDING_DIM = 1024

    def __init__(
        self,
        in_channels: int = 3,
        embedding_dim: int | None = EMBEDDING_DIM,
        checkpoint: str | None = None,
        normalize: bool = True,
    ) -> None:
        super().__init__()
        who = type(self).__name__
        _check_arguments(who, in_channels, embedding_dim, self.EMBEDDING_DIM)
        state = read_upstream_state(checkpoint, who, prefix="visual.")
        self.preprocess = _Preprocess(who, self.INPUT_RESOLUTION, CLIP_MEAN, CLIP_STD, normalize)
        self.visual = ModifiedResNet(self.EMBEDDING_DIM, input_resolution=self.INPUT_RESOLUTION)
        load_upstream_state(self.visual, state, checkpoint, who)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Forward pass.

        Args:
            x: (B, 3, H, W) float in [0, 1].

        Returns:
            (B, 1024) embeddings.
        """
        return self.visual(self.preprocess(x))


# --- R3M -----------------------------------------------------------------------------------


class R3MEncoder(nn.Module):
    """R3M's ResNet-50 (Nair et al. 2022): (B, 3, H, W) in [0, 1] -> (B, 2048).

    The trunk is torchvision's ResNet-50 with its classifier removed (upstream sets
    ``convnet.fc = Identity``), so the output is the 2048-d global-average-pooled feature.
    Upstream takes [0, 255] images, divides by 255 and applies the ImageNet normalisation; navlab
    images are already in [0, 1], so only the normalisation is applied.

    Checkpoints (``checkpoint``): R3M's released ``model.pt`` (``{"r3m": state dict}`` of the
    DataParallel-wrapped R3M module, keys ``module.convnet.*``; the language-head keys are
    ignored), or a state dict of the ResNet-50 trunk alone (torchvision keys without ``fc``).

    Args:
        in_channels: must be 3.
        embedding_dim: None or 2048.
        checkpoint: a local R3M checkpoint, or None for torchvision's random initialisation.
        img_size: side the input is resized to (R3M trains and evaluates at 224); None feeds
            the input at its own size (the trunk pools adaptively; faster, but off the
            training resolution).
        normalize: apply the ImageNet normalisation inside the module.

    Raises:
        FileNotFoundError: ``checkpoint`` does not exist.
        ValueError: in_channels != 3, embedding_dim != 2048, or a checkpoint that cannot be
            read or does not fit the ResNet-50 trunk.
    """

    WEIGHT_INIT_ARGS: ClassVar[tuple[str, ...]] = ("checkpoint",)
    EMBEDDING_DIM = 2048

    def __init__(
        self,
        in_channels: int = 3,
        embedding_dim: int | None = EMBEDDING_DIM,
        checkpoint: str | None = None,
        img_size: int | None = 224,
        normalize: bool = True,
    ) -> None:
        super().__init__()
        who = type(self).__name__
        _check_arguments(who, in_channels, embedding_dim, self.EMBEDDING_DIM)
        state = read_upstream_state(checkpoint, who, prefix="convnet.")
        self.preprocess = _Preprocess(who, img_size, IMAGENET_MEAN, IMAGENET_STD, normalize)
        self.convnet = resnet50(weights=None)
        self.convnet.fc = nn.Identity()
        load_upstream_state(self.convnet, state, checkpoint, who)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Forward pass.

        Args:
            x: (B, 3, H, W) float in [0, 1].

        Returns:
            (B, 2048) embeddings.
        """
        return self.convnet(self.preprocess(x))


# --- ViT (MVP, VC-1) -----------------------------------------------------------------------


class ViTArch(NamedTuple):
    """Sizes of one ViT: width, depth, heads, patch side."""

    dim: int
    depth: int
    heads: int
    patch: int


# MVP's ViT-S uses 12 heads of 32 channels (ir413/mvp vit_s16), not DeiT's 6; ViT-B and ViT-L
# are the standard sizes both MVP and VC-1 use.
VIT_ARCHS = {
    "vits16": ViTArch(dim=384, depth=12, heads=12, patch=16),
    "vitb16": ViTArch(dim=768, depth=12, heads=12, patch=16),
    "vitl16": ViTArch(dim=1024, depth=24, heads=16, patch=16),
}


class PatchEmbed(nn.Module):
    """Non-overlapping patches to tokens with one strided convolution (``patch_embed.proj``)."""

    def __init__(self, patch: int, dim: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(3, dim, patch, stride=patch)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Forward pass.

        Args:
            x: (B, 3, H, W).

        Returns:
            (B, H W / patch^2, dim) tokens, row-major.
        """
        return self.proj(x).flatten(2).transpose(1, 2)


class Attention(nn.Module):
    """Multi-head self-attention with one fused ``qkv`` projection (q, k, v stacked in that
    order along the output) and an output projection ``proj``."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Forward pass.

        Args:
            x: (B, L, dim).

        Returns:
            (B, L, dim).
        """
        b, n, d = x.shape
        qkv = self.qkv(x).view(b, n, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2])  # (B, heads, L, d / heads)
        return self.proj(out.transpose(1, 2).reshape(b, n, d))


class Mlp(nn.Module):
    """fc1 -> GELU (exact) -> fc2, hidden width 4 x dim."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, 4 * dim)
        self.fc2 = nn.Linear(4 * dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Forward pass.

        Args:
            x: (B, L, dim).

        Returns:
            (B, L, dim).
        """
        return self.fc2(F.gelu(self.fc1(x)))


class Block(nn.Module):
    """Pre-norm transformer block: x + attn(norm1(x)), then + mlp(norm2(x)); LayerNorm eps 1e-6."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = Attention(dim, heads)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = Mlp(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Forward pass.

        Args:
            x: (B, L, dim).

        Returns:
            (B, L, dim).
        """
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class VisionTransformer(nn.Module):
    """The ViT encoder of MAE-style checkpoints (timm's key layout, no classifier head).

    Args:
        arch: sizes (see ``VIT_ARCHS``).
        img_size: input side, a multiple of the patch side; fixes the number of positional
            embeddings.
    """

    def __init__(self, arch: ViTArch, img_size: int) -> None:
        super().__init__()
        tokens = (img_size // arch.patch) ** 2
        self.patch_embed = PatchEmbed(arch.patch, arch.dim)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, arch.dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, tokens + 1, arch.dim))
        self.blocks = nn.Sequential(*(Block(arch.dim, arch.heads) for _ in range(arch.depth)))
        self.norm = nn.LayerNorm(arch.dim, eps=1e-6)
        # timm's initialisation (truncated normal, std 0.02; Xavier-uniform linears).
        nn.init.trunc_normal_(self.pos_embed, std=0.02)
        nn.init.normal_(self.cls_token, std=1e-6)
        for module in self.blocks.modules():
            if isinstance(module, nn.Linear):
                nn.init.xavier_uniform_(module.weight)
                nn.init.zeros_(module.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Forward pass.

        Args:
            x: (B, 3, img_size, img_size) normalised.

        Returns:
            (B, dim) CLS features.
        """
        x = self.patch_embed(x)
        cls = self.cls_token.expand(x.shape[0], -1, -1)
        x = torch.cat([cls, x], dim=1) + self.pos_embed  # (B, 1 + tokens, dim)
        return self.norm(self.blocks(x))[:, 0]


class ViTMAEEncoder(nn.Module):
    """The ViT trunks of MVP and VC-1 (masked-autoencoder pretraining): (B, 3, H, W) -> (B, dim).

    The output is the CLS token after the final LayerNorm: VC-1's ``use_cls`` feature and what
    MVP's encoder returns (it normalises the CLS token; LayerNorm acts per token, so both are
    the same). No masking at inference. Input is resized to ``img_size`` inside the module and
    normalised with the ImageNet statistics (both projects' preprocessing).

    Checkpoints (``checkpoint``): the released files store ``{"model": state dict}`` in timm's
    layout (``patch_embed.proj``, ``cls_token``, ``pos_embed``, ``blocks.N.{norm1, attn.qkv,
    attn.proj, norm2, mlp.fc1, mlp.fc2}``, ``norm``); ``state_dict`` wrappers and ``module.``
    prefixes are removed, and MAE decoder and ``mask_token`` keys are ignored, as VC-1's loader
    does. ``pos_embed`` is not interpolated: ``img_size`` must match the file (MVP's ViT-L
    "vitl-256" file needs img_size=256).

    Args:
        arch: "vits16" (MVP ViT-S, 384-d), "vitb16" (768-d) or "vitl16" (1024-d).
        in_channels: must be 3.
        embedding_dim: None or the arch's width.
        checkpoint: a local MVP or VC-1 checkpoint, or None for timm's random initialisation.
        img_size: side the input is resized to and the positional embedding is for.
        normalize: apply the ImageNet normalisation inside the module.

    Raises:
        FileNotFoundError: ``checkpoint`` does not exist.
        ValueError: unknown arch, in_channels != 3, embedding_dim other than the arch's width,
            img_size not a multiple of 16, or a checkpoint that cannot be read or does not fit.
    """

    WEIGHT_INIT_ARGS: ClassVar[tuple[str, ...]] = ("checkpoint",)

    def __init__(
        self,
        arch: str = "vitb16",
        in_channels: int = 3,
        embedding_dim: int | None = None,
        checkpoint: str | None = None,
        img_size: int = 224,
        normalize: bool = True,
    ) -> None:
        super().__init__()
        who = f"{type(self).__name__}({arch})"
        if arch not in VIT_ARCHS:
            raise ValueError(f"{who}: arch must be one of {sorted(VIT_ARCHS)}, got {arch!r}")
        _check_arguments(who, in_channels, embedding_dim, VIT_ARCHS[arch].dim)
        patch = VIT_ARCHS[arch].patch
        if img_size % patch:
            raise ValueError(f"{who}: img_size must be a multiple of {patch}, got {img_size}")
        state = read_upstream_state(checkpoint, who, drop=("decoder", "mask_token"))
        self.preprocess = _Preprocess(who, img_size, IMAGENET_MEAN, IMAGENET_STD, normalize)
        self.vit = VisionTransformer(VIT_ARCHS[arch], img_size)
        load_upstream_state(self.vit, state, checkpoint, who)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Forward pass.

        Args:
            x: (B, 3, H, W) float in [0, 1].

        Returns:
            (B, dim) embeddings.
        """
        return self.vit(self.preprocess(x))
