"""Published encoders (CLIP-RN50, R3M, MVP/VC-1 ViTs): upstream key layouts, checkpoint formats,
reference formulas, preprocessing, artifacts and every error path."""

import copy
import logging
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
import torchvision.transforms.functional as TF
from hydra.errors import InstantiationException
from hydra.utils import instantiate
from torch import nn
from torchvision.models import resnet50

from navlab.encoders import (
    CLIPResNetEncoder,
    R3MEncoder,
    ViTMAEEncoder,
    load_encoder,
    read_artifact,
    save_encoder,
)
from navlab.encoders.published import (
    VIT_ARCHS,
    AttentionPool2d,
    Block,
    VisionTransformer,
    ViTArch,
    resize_center,
)

# A tiny ViT in the same code (registered by the fixture below) and a 2 x 2 patch grid keep
# the checkpoint tests cheap; the published sizes are checked on the meta device.
SMALL_VIT = {"arch": "vitt16", "img_size": 32}


@pytest.fixture(autouse=True)
def tiny_vit_arch(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(VIT_ARCHS, "vitt16", ViTArch(dim=32, depth=2, heads=2, patch=16))


def gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def images(*shape: int, seed: int = 0) -> torch.Tensor:
    return torch.rand(*shape, generator=gen(seed))


def randomise(module: nn.Module, seed: int) -> nn.Module:
    """Perturb every parameter and buffer (BN statistics included), so that outputs depend on
    all of them (CLIP's zero-initialised residual branches would otherwise hide them)."""
    g = gen(seed)
    with torch.no_grad():
        for name, t in module.state_dict().items():
            if not name.endswith("num_batches_tracked"):
                # Relative noise keeps a 50-layer network's activations in range.
                scale = float(t.abs().mean()) or 1.0
                t.add_(torch.randn(t.shape, generator=g) * 0.1 * scale)
    return module.eval()


def assert_same_state(a: nn.Module, b: nn.Module) -> None:
    sa, sb = a.state_dict(), b.state_dict()
    assert list(sa) == list(sb)
    for key in sa:
        assert torch.equal(sa[key], sb[key]), key


def build(cls: type[nn.Module], **kwargs) -> nn.Module:
    torch.manual_seed(kwargs.pop("seed", 0))
    return cls(**kwargs).eval()


# --- key layouts and sizes (the upstream names and shapes, written out by hand) -----------


def shapes(module: nn.Module) -> dict[str, tuple[int, ...]]:
    return {k: tuple(v.shape) for k, v in module.state_dict().items()}


def test_clip_image_tower_has_openai_keys_shapes_and_size():
    with torch.device("meta"):
        visual = CLIPResNetEncoder().visual
    s = shapes(visual)
    assert s["conv1.weight"] == (32, 3, 3, 3)  # the 3-conv stem: 3 -> 32 -> 32 -> 64
    assert s["conv3.weight"] == (64, 32, 3, 3)
    assert s["layer1.0.downsample.0.weight"] == (256, 64, 1, 1)  # "-1" is the parameter-free pool
    assert s["layer2.0.downsample.1.running_var"] == (512,)
    assert s["layer4.2.bn3.weight"] == (2048,)
    assert "layer3.6.conv1.weight" not in s and "layer3.5.conv1.weight" in s  # (3, 4, 6, 3)
    assert s["attnpool.positional_embedding"] == (7 * 7 + 1, 2048)
    assert s["attnpool.q_proj.weight"] == (2048, 2048)
    assert s["attnpool.c_proj.weight"] == (1024, 2048)
    assert not any(k.startswith("fc") for k in s)
    # CLIP RN50's image tower has 38.3M parameters.
    assert sum(p.numel() for p in visual.parameters()) == 38_316_896


def test_r3m_trunk_is_torchvision_resnet50_without_fc():
    with torch.device("meta"):
        trunk = R3MEncoder().convnet
    reference = resnet50(weights=None).state_dict()
    assert set(trunk.state_dict()) == {k for k in reference if not k.startswith("fc.")}
    assert sum(p.numel() for p in trunk.parameters()) == 25_557_032 - (2048 * 1000 + 1000)


@pytest.mark.parametrize(
    ("arch", "dim", "depth", "params"),
    # ViT-S/16 22M (MVP), ViT-B/16 86M, ViT-L/16 303M, without a classifier head.
    [
        ("vits16", 384, 12, 21_665_664),
        ("vitb16", 768, 12, 85_798_656),
        ("vitl16", 1024, 24, 303_301_632),
    ],
)
def test_vit_has_timm_keys_shapes_and_size(arch: str, dim: int, depth: int, params: int):
    with torch.device("meta"):
        vit = ViTMAEEncoder(arch=arch).vit
    s = shapes(vit)
    assert s["cls_token"] == (1, 1, dim)
    assert s["pos_embed"] == (1, 14 * 14 + 1, dim)
    assert s["patch_embed.proj.weight"] == (dim, 3, 16, 16)
    last = depth - 1
    assert s[f"blocks.{last}.attn.qkv.weight"] == (3 * dim, dim)
    assert s[f"blocks.{last}.attn.proj.bias"] == (dim,)
    assert s[f"blocks.{last}.mlp.fc1.weight"] == (4 * dim, dim)
    assert s[f"blocks.{last}.mlp.fc2.weight"] == (dim, 4 * dim)
    assert s["blocks.0.norm1.weight"] == s["blocks.0.norm2.bias"] == s["norm.weight"] == (dim,)
    assert f"blocks.{depth}.norm1.weight" not in s
    assert sum(p.numel() for p in vit.parameters()) == params


def test_vit_img_size_sets_the_positional_embedding():
    with torch.device("meta"):
        assert ViTMAEEncoder(arch="vitl16", img_size=256).vit.pos_embed.shape == (1, 257, 1024)


# --- reference formulas --------------------------------------------------------------------


def test_attention_pool_matches_clips_multi_head_attention_formula():
    torch.manual_seed(0)
    pool = AttentionPool2d(grid=3, dim=16, heads=4, output_dim=8).eval()
    x = torch.randn(2, 16, 3, 3)
    # openai/CLIP AttentionPool2d: (HW+1, N, C) tokens through F.multi_head_attention_forward.
    t = x.flatten(2).permute(2, 0, 1)
    t = torch.cat([t.mean(dim=0, keepdim=True), t]) + pool.positional_embedding[:, None]
    expected, _ = F.multi_head_attention_forward(
        t, t, t, 16, 4,
        in_proj_weight=None,
        in_proj_bias=torch.cat([pool.q_proj.bias, pool.k_proj.bias, pool.v_proj.bias]),
        bias_k=None, bias_v=None, add_zero_attn=False, dropout_p=0.0,
        out_proj_weight=pool.c_proj.weight, out_proj_bias=pool.c_proj.bias,
        training=False, need_weights=False, use_separate_proj_weight=True,
        q_proj_weight=pool.q_proj.weight, k_proj_weight=pool.k_proj.weight,
        v_proj_weight=pool.v_proj.weight,
    )  # fmt: skip
    with torch.no_grad():
        assert torch.allclose(pool(x), expected[0], atol=1e-5)


def test_vit_block_matches_a_pre_norm_transformer_layer():
    torch.manual_seed(0)
    block = randomise(Block(dim=32, heads=4), seed=1)
    ref = nn.TransformerEncoderLayer(
        32, 4, 128, dropout=0.0, activation="gelu", layer_norm_eps=1e-6, batch_first=True,
        norm_first=True,
    ).eval()  # fmt: skip
    with torch.no_grad():
        ref.self_attn.in_proj_weight.copy_(block.attn.qkv.weight)  # q, k, v stacked as timm
        ref.self_attn.in_proj_bias.copy_(block.attn.qkv.bias)
        for dst, src in [
            (ref.self_attn.out_proj, block.attn.proj),
            (ref.linear1, block.mlp.fc1),
            (ref.linear2, block.mlp.fc2),
            (ref.norm1, block.norm1),
            (ref.norm2, block.norm2),
        ]:
            dst.load_state_dict(src.state_dict())
        x = torch.randn(2, 5, 32)
        assert torch.allclose(block(x), ref(x), atol=1e-5)


def test_vit_output_is_the_final_norm_of_the_cls_token():
    vit = randomise(VisionTransformer(VIT_ARCHS["vitt16"], img_size=32), seed=2)
    x = torch.randn(2, 3, 32, 32)
    with torch.no_grad():
        tokens = vit.patch_embed(x)
        # VC-1 adds pos_embed to the patches, then cls_token + pos_embed[:, :1] in front.
        tokens = tokens + vit.pos_embed[:, 1:]
        cls = (vit.cls_token + vit.pos_embed[:, :1]).expand(2, -1, -1)
        expected = vit.norm(vit.blocks(torch.cat([cls, tokens], dim=1)))[:, 0]
        assert torch.allclose(vit(x), expected, atol=1e-6)
        # Patches are read row-major: a change in the top-right patch moves only its token.
        y = x.clone()
        y[:, :, :16, 16:] += 1.0
        diff = (vit.patch_embed(y) - vit.patch_embed(x)).abs().sum(dim=(0, 2))
        assert diff[1] > 0 and diff[[0, 2, 3]].eq(0).all()


@pytest.mark.parametrize(("shape", "size"), [((2, 3, 84, 84), 224), ((1, 3, 60, 100), 32)])
def test_resize_center_matches_torchvision_resize_then_center_crop(shape, size):
    x = images(*shape)
    expected = TF.center_crop(TF.resize(x, size, antialias=True), [size, size])
    assert torch.allclose(resize_center(x, size), expected, atol=1e-5)


def test_resize_center_leaves_the_right_size_alone():
    x = images(1, 3, 32, 32)
    assert resize_center(x, 32) is x


def test_r3m_is_imagenet_normalised_resnet50_at_224():
    src = randomise(resnet50(weights=None), seed=3)
    src.fc = nn.Identity()
    encoder = R3MEncoder()
    encoder.convnet.load_state_dict(src.state_dict())
    x = images(1, 3, 84, 84)
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    up = F.interpolate(x, size=(224, 224), mode="bilinear", align_corners=False)
    with torch.no_grad():
        out = encoder.eval()(x)
        assert out.shape == (1, 2048)
        assert torch.allclose(out, src((up - mean) / std), rtol=1e-4, atol=1e-5)


# --- checkpoints in the upstream file layouts ---------------------------------------------


def test_clip_loads_a_full_clip_state_dict_and_embeds_like_the_source(tmp_path: Path):
    src = randomise(build(CLIPResNetEncoder), seed=4)
    full = {f"visual.{k}": v for k, v in src.visual.state_dict().items()}
    # Text-tower entries of the whole CLIP model are ignored.
    full |= {"token_embedding.weight": torch.zeros(8, 4), "logit_scale": torch.ones([])}
    full["input_resolution"] = torch.tensor(224)
    torch.save(full, tmp_path / "clip.pt")
    loaded = build(CLIPResNetEncoder, checkpoint=str(tmp_path / "clip.pt"), seed=5)
    assert_same_state(loaded, src)
    x = images(1, 3, 84, 84)
    with torch.no_grad():
        assert torch.equal(loaded(x), src(x))


def test_clip_loads_an_image_tower_state_dict(tmp_path: Path):
    src = randomise(build(CLIPResNetEncoder), seed=6)
    torch.save(src.visual.state_dict(), tmp_path / "visual.pt")
    assert_same_state(build(CLIPResNetEncoder, checkpoint=str(tmp_path / "visual.pt"), seed=7), src)


class _CLIPHolder(nn.Module):
    """Stands in for OpenAI's TorchScript CLIP: ``visual`` plus text-side parameters."""

    def __init__(self, visual: nn.Module) -> None:
        super().__init__()
        self.visual = visual
        self.logit_scale = nn.Parameter(torch.ones([]))
        self.token_embedding = nn.Embedding(8, 4)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.logit_scale


@pytest.mark.filterwarnings("ignore:`torch.jit.trace:FutureWarning")
@pytest.mark.filterwarnings("ignore:'torch.load' received a zip file:UserWarning")
def test_clip_loads_a_torchscript_fp16_archive(tmp_path: Path):
    src = randomise(build(CLIPResNetEncoder), seed=8)
    # The released RN50.pt is a traced, fp16 CLIP model.
    holder = _CLIPHolder(copy.deepcopy(src.visual)).half()
    torch.jit.trace(holder, torch.ones(2, dtype=torch.half)).save(str(tmp_path / "RN50.pt"))
    with pytest.raises(RuntimeError, match="TorchScript"):
        torch.load(tmp_path / "RN50.pt", weights_only=True)
    loaded = build(CLIPResNetEncoder, checkpoint=str(tmp_path / "RN50.pt"), seed=9)
    assert all(p.dtype == torch.float32 for p in loaded.parameters())
    src.visual.half().float()  # the values the fp16 file holds
    assert_same_state(loaded, src)


def test_r3m_loads_its_released_snapshot_layout(tmp_path: Path):
    src = randomise(build(R3MEncoder, img_size=None), seed=10)
    # r3m train_representation.save_snapshot: {"r3m": DataParallel(R3M).state_dict()}, whose
    # keys are module.convnet.* plus the language head (dropped by upstream's load_r3m).
    r3m = {f"module.convnet.{k}": v for k, v in src.convnet.state_dict().items()}
    r3m["module.lang_rew.pred.0.weight"] = torch.zeros(4, 4)
    torch.save({"r3m": r3m, "global_step": 7}, tmp_path / "model.pt")
    loaded = build(R3MEncoder, checkpoint=str(tmp_path / "model.pt"), img_size=None, seed=11)
    assert_same_state(loaded, src)
    x = images(2, 3, 32, 32)
    with torch.no_grad():
        assert torch.equal(loaded(x), src(x))


def test_r3m_loads_a_bare_trunk_state_dict(tmp_path: Path):
    src = randomise(build(R3MEncoder), seed=12)
    torch.save(src.convnet.state_dict(), tmp_path / "trunk.pt")
    assert_same_state(build(R3MEncoder, checkpoint=str(tmp_path / "trunk.pt"), seed=13), src)


def mae_checkpoint(vit: nn.Module) -> dict:
    """VC-1 / MVP layout: {"model": the whole MAE model's state dict}, decoder included."""
    model = dict(vit.state_dict())
    model["mask_token"] = torch.zeros(1, 1, 16)
    model["decoder_embed.weight"] = torch.zeros(16, 32)
    model["decoder_blocks.0.norm1.weight"] = torch.zeros(16)
    return {"model": model}


@pytest.mark.parametrize(
    "wrap",
    [
        mae_checkpoint,
        lambda vit: {"model": vit.state_dict()},  # MVP's encoder-only files
        lambda vit: {"state_dict": {f"module.{k}": v for k, v in vit.state_dict().items()}},
    ],
    ids=["vc1-mae", "mvp", "ddp-state-dict"],
)
def test_vit_loads_mae_checkpoints_and_embeds_like_the_source(tmp_path: Path, wrap):
    src = randomise(build(ViTMAEEncoder, **SMALL_VIT), seed=14)
    torch.save(wrap(src.vit), tmp_path / "vit.pth")
    loaded = build(ViTMAEEncoder, checkpoint=str(tmp_path / "vit.pth"), **SMALL_VIT, seed=15)
    assert_same_state(loaded, src)
    x = images(2, 3, 84, 84)
    with torch.no_grad():
        out = loaded(x)
        assert out.shape == (2, 32)
        assert torch.equal(out, src(x))


# --- forward on navlab frames -----------------------------------------------------------


@pytest.mark.parametrize(
    ("cls", "kwargs", "dim"),
    [
        (CLIPResNetEncoder, {}, 1024),
        (ViTMAEEncoder, {"arch": "vits16"}, 384),
    ],
)
def test_forward_of_navlab_frames_gives_the_embedding(cls, kwargs, dim):
    encoder = build(cls, **kwargs)
    with torch.no_grad():
        out = encoder(images(2, 3, 84, 84))
    assert out.shape == (2, dim)
    assert torch.isfinite(out).all()


def test_uint8_frames_are_refused():
    with pytest.raises(TypeError, match="to_float_image"):
        build(ViTMAEEncoder, **SMALL_VIT)(torch.zeros(1, 3, 32, 32, dtype=torch.uint8))


# --- artifacts ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("cls", "kwargs", "size"),
    [
        (CLIPResNetEncoder, {}, None),  # state only: every CLIP forward is 224 x 224
        (R3MEncoder, {"img_size": None}, 32),
        (ViTMAEEncoder, SMALL_VIT, 32),
    ],
)
def test_artifact_rebuilds_without_the_checkpoint_file(tmp_path: Path, cls, kwargs, size):
    src = randomise(build(cls, **kwargs), seed=16)
    # The config names the published file the encoder started from; it is gone by now.
    gone = str(tmp_path / "published.pt")
    config = {"_target_": f"navlab.encoders.{cls.__name__}", "checkpoint": gone, **kwargs}
    artifact = save_encoder(tmp_path / "encoder.pt", src, config)
    assert read_artifact(artifact)["config"]["checkpoint"] == gone
    loaded = load_encoder(artifact)
    assert type(loaded) is cls
    assert_same_state(loaded, src)
    if size is not None:
        x = images(2, 3, size, size)
        with torch.no_grad():
            assert torch.equal(loaded(x), src(x))


# --- errors ------------------------------------------------------------------------------


@pytest.mark.parametrize("cls", [CLIPResNetEncoder, R3MEncoder, ViTMAEEncoder])
def test_missing_checkpoint_names_the_path_and_the_config_key(tmp_path: Path, cls):
    path = tmp_path / "nowhere" / "weights.pt"
    with pytest.raises(FileNotFoundError) as info:
        cls(checkpoint=str(path))
    message = str(info.value)
    assert str(path) in message and "encoder.checkpoint" in message and "\n" not in message


def test_keys_of_another_model_are_refused_with_a_few_of_the_files_keys(tmp_path: Path):
    torch.save(nn.Sequential(nn.Conv2d(3, 4, 3), nn.BatchNorm2d(4)).state_dict(), tmp_path / "x.pt")
    with pytest.raises(ValueError) as info:
        ViTMAEEncoder(checkpoint=str(tmp_path / "x.pt"), **SMALL_VIT)
    message = str(info.value)
    assert message.startswith(f"{tmp_path / 'x.pt'}: weights do not fit ViTMAEEncoder(vitt16)")
    assert "missing key 'cls_token'" in message
    assert "the file's keys begin '0.weight', '0.bias', '1.weight'" in message
    assert "\n" not in message


def test_an_imagenet_resnet50_with_its_classifier_does_not_pass_for_r3m(tmp_path: Path):
    torch.save(resnet50(weights=None).state_dict(), tmp_path / "imagenet.pth")
    with pytest.raises(ValueError, match="unexpected key 'fc.weight'"):
        R3MEncoder(checkpoint=str(tmp_path / "imagenet.pth"))


def test_a_checkpoint_of_another_size_is_refused_by_shape(tmp_path: Path):
    # MVP's ViT-L file is for 256 x 256 input: 16 x 16 + 1 positions, not 14 x 14 + 1.
    state = dict(build(ViTMAEEncoder, **SMALL_VIT).vit.state_dict())
    state["pos_embed"] = torch.zeros(1, 17, 32)
    torch.save({"model": state}, tmp_path / "vit.pth")
    with pytest.raises(ValueError, match=r"pos_embed: expected shape \[1, 5, 32\], got \[1, 17"):
        ViTMAEEncoder(checkpoint=str(tmp_path / "vit.pth"), **SMALL_VIT)


def test_files_that_are_not_state_dicts_are_refused(tmp_path: Path):
    torch.save(torch.zeros(3), tmp_path / "tensor.pt")
    with pytest.raises(ValueError, match="expected a state dict"):
        ViTMAEEncoder(checkpoint=str(tmp_path / "tensor.pt"), **SMALL_VIT)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="junk.pt: not readable by torch.load"):
        ViTMAEEncoder(checkpoint=str(tmp_path / "junk.pt"), **SMALL_VIT)


@pytest.mark.parametrize("cls", [CLIPResNetEncoder, R3MEncoder, ViTMAEEncoder])
def test_only_rgb_input_is_accepted(cls):
    with pytest.raises(ValueError, match="in_channels must be 3.*got 4"):
        cls(in_channels=4)


@pytest.mark.parametrize(
    ("cls", "kwargs", "native"),
    [(CLIPResNetEncoder, {}, 1024), (R3MEncoder, {}, 2048), (ViTMAEEncoder, SMALL_VIT, 32)],
)
def test_embedding_dim_must_be_the_published_output(cls, kwargs, native):
    with pytest.raises(ValueError, match=rf"embedding_dim must be {native} \(.*\), got 512"):
        cls(embedding_dim=512, **kwargs)


def test_unknown_vit_arch_and_odd_img_size_are_refused():
    with pytest.raises(ValueError, match="arch must be one of"):
        ViTMAEEncoder(arch="vith14")
    with pytest.raises(ValueError, match="multiple of 16"):
        ViTMAEEncoder(arch="vits16", img_size=40)


def test_random_weights_are_warned_about_and_loaded_ones_are_not(tmp_path: Path, caplog):
    logger = "navlab.encoders.published"
    with caplog.at_level(logging.WARNING, logger=logger):
        src = ViTMAEEncoder(**SMALL_VIT)
    assert "no checkpoint" in caplog.text and "random" in caplog.text
    torch.save({"model": src.vit.state_dict()}, tmp_path / "vit.pth")
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger=logger):
        ViTMAEEncoder(checkpoint=str(tmp_path / "vit.pth"), **SMALL_VIT)
    assert caplog.text == ""


# --- configs ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "cls", "env"),
    [
        ("clip_rn50", CLIPResNetEncoder, "NAVLAB_CLIP_RN50"),
        ("r3m", R3MEncoder, "NAVLAB_R3M"),
        ("mvp", ViTMAEEncoder, "NAVLAB_MVP"),
        ("vc1", ViTMAEEncoder, "NAVLAB_VC1"),
    ],
)
def test_config_builds_the_encoder_and_reads_the_checkpoint_from_the_env(
    compose_cfg, monkeypatch, tmp_path: Path, name, cls, env
):
    monkeypatch.delenv(env, raising=False)
    # RGB data: encoder.in_channels follows data.channels.
    cfg = compose_cfg("pretrain", [f"encoder={name}", "data=streetlearn_play"])
    assert cfg.encoder.in_channels == 3 and cfg.encoder.checkpoint is None
    encoder = instantiate(cfg.encoder).eval()
    assert type(encoder) is cls
    with torch.no_grad():
        assert encoder(images(1, 3, 84, 84)).shape == (1, cfg.encoder.embedding_dim)
    missing = tmp_path / f"{name}.pt"
    monkeypatch.setenv(env, str(missing))
    cfg = compose_cfg("pretrain", [f"encoder={name}", "data=streetlearn_play"])
    assert cfg.encoder.checkpoint == str(missing)
    with pytest.raises(InstantiationException, match="encoder.checkpoint") as info:
        instantiate(cfg.encoder)
    assert str(missing) in str(info.value)
