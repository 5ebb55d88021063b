"""BEV perception criteria (eqs. 2.2, 2.4, classifier) against hand formulas; frozen-encoder fit."""

from functools import partial

import lightning as L
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.data import DataLoader

from datamodules.fpv_bev import FPVBEVDataModule
from navlab import objectives
from navlab.encoders import BEVDecoder, load_encoder, save_encoder, to_float_image
from navlab.envs.pointnav.dataset import record_fpv_bev
from navlab.pretrain import (
    BEVClassifierCriterion,
    BEVContrastiveCriterion,
    EncoderPretrainModule,
    ReconstructionCriterion,
    VAECriterion,
)
from navlab.samplers import TCNSampler, UniformSampler

B, D, S = 6, 16, 8


class TinyEncoder(nn.Module):
    """Conv -> (BatchNorm) -> ReLU -> mean pool -> Linear: small enough for hand checks."""

    def __init__(self, in_channels: int = 3, dim: int = D, norm: bool = False) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(in_channels, 8, 3, stride=2),
            nn.BatchNorm2d(8) if norm else nn.Identity(),
            nn.ReLU(),
            nn.AdaptiveAvgPool2d(1),
            nn.Flatten(),
            nn.Linear(8, dim),
        )

    def forward(self, x):
        return self.body(x)


def hand_batch(seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    frames = {
        k: torch.randint(0, 256, (B, 3, 12, 12), generator=g, dtype=torch.uint8)
        for k in ("anchor", "positive", "negative")
    }
    target = (torch.rand(B, 1, S, S, generator=g) < 0.4).to(torch.uint8)
    label = torch.randint(0, 6, (B,), generator=g)
    return {**frames, "target": target, "label": label}


def embed(encoder, batch, key):
    return encoder(to_float_image(batch[key]))


def hand_iou(logits, target):
    pred, truth = logits.numpy() > 0, target.numpy() > 0
    return (pred & truth).sum() / (pred | truth).sum()


def test_contrastive_criterion_is_eq_2_4_with_every_negative_of_the_batch():
    torch.manual_seed(0)
    encoder, decoder = TinyEncoder(), BEVDecoder(D, S, base_channels=32)
    crit = BEVContrastiveCriterion(decoder, beta=0.7, temperature=0.2)
    batch = hand_batch()
    out = crit(encoder, batch)
    a, p, n = (embed(encoder, batch, k) for k in ("anchor", "positive", "negative"))
    logits = decoder(a)
    target = batch["target"].float()
    # InfoNCE by hand: cosines of anchor i to its positive, then to all B negatives.
    cos = lambda x, y: F.normalize(x, dim=1) @ F.normalize(y, dim=1).T  # noqa: E731
    scores = torch.cat([torch.diagonal(cos(a, p))[:, None], cos(a, n)], dim=1) / 0.2
    nce = (torch.logsumexp(scores, 1) - scores[:, 0]).mean()
    bce = -(target * F.logsigmoid(logits) + (1 - target) * F.logsigmoid(-logits)).mean()
    torch.testing.assert_close(out["infonce"], nce)
    torch.testing.assert_close(out["reconstruction"], bce)
    torch.testing.assert_close(out["loss"], bce + 0.7 * nce)
    expected = objectives.contrastive_reconstruction_loss(
        logits, target, a, p, n, beta=0.7, temperature=0.2
    )
    torch.testing.assert_close(out["loss"], expected)
    assert out["iou"].item() == pytest.approx(hand_iou(logits.detach(), target))
    assert crit.bev_head() is decoder
    with pytest.raises(ValueError, match="beta: expected >= 0"):
        BEVContrastiveCriterion(decoder, beta=-1)
    with pytest.raises(KeyError, match=r"columns.target=\[bev, anchor\]"):
        crit(encoder, {k: v for k, v in batch.items() if k != "target"})


def test_vae_criterion_is_the_elbo_of_a_reparameterised_sample():
    torch.manual_seed(0)
    encoder = TinyEncoder()
    crit = VAECriterion(D, latent_dim=4, bev_size=S, beta=0.5, base_channels=32)
    batch = hand_batch(1)
    torch.manual_seed(123)
    out = crit(encoder, batch)
    torch.manual_seed(123)
    eps = torch.randn(B, 4)
    emb = embed(encoder, batch, "anchor")
    mu, logvar = crit.head.to_latent(emb), crit.logvar(emb)
    logits = crit.head.decode(mu + eps * torch.exp(0.5 * logvar))
    target = batch["target"].float()
    rec = -(target * F.logsigmoid(logits) + (1 - target) * F.logsigmoid(-logits))
    rec = rec.flatten(1).sum(1).mean()
    kl = (-0.5 * (1 + logvar - mu**2 - logvar.exp()).sum(1)).mean()
    torch.testing.assert_close(out["reconstruction"], rec)
    torch.testing.assert_close(out["kl"], kl)
    torch.testing.assert_close(out["loss"], rec + 0.5 * kl)
    torch.testing.assert_close(
        out["loss"], objectives.elbo_loss(logits, target, mu, logvar, beta=0.5)
    )
    # IoU is that of the BEV decoded from the mean, the bev_head's output.
    assert out["iou"].item() == pytest.approx(hand_iou(crit.head.decode(mu).detach(), target))
    # Another draw of eps gives another loss: the sample is really random.
    assert not torch.allclose(crit(encoder, batch)["loss"], out["loss"])


def test_vae_bev_head_is_the_decoder_of_mu_and_round_trips(tmp_path):
    torch.manual_seed(0)
    crit = VAECriterion(D, latent_dim=4, bev_size=S, base_channels=32)
    emb = torch.randn(5, D)
    head = crit.bev_head()
    torch.testing.assert_close(head(emb), crit.head.decode(crit.head.to_latent(emb)))
    # The mean head is a plain linear map of the embedding.
    lin = crit.head.to_latent
    torch.testing.assert_close(head.to_latent(emb), emb @ lin.weight.T + lin.bias)
    path = save_encoder(tmp_path / "decoder.pt", head, head.config)
    loaded = load_encoder(path)
    assert loaded.latent_dim == 4 and not loaded.training
    torch.testing.assert_close(loaded(emb), head(emb))
    with pytest.raises(ValueError, match=r"code of shape \(B, 4\)"):
        head.decode(emb)


def test_classifier_criterion_is_cross_entropy_on_the_label():
    torch.manual_seed(0)
    encoder = TinyEncoder()
    crit = BEVClassifierCriterion(D, num_classes=6)
    batch = hand_batch(2)
    out = crit(encoder, batch)
    logits = crit.head(embed(encoder, batch, "anchor")).detach().numpy().astype(np.float64)
    label = batch["label"].numpy()
    log_softmax = logits - np.log(np.exp(logits).sum(1, keepdims=True))
    assert out["loss"].item() == pytest.approx(-log_softmax[np.arange(B), label].mean(), rel=1e-5)
    assert out["accuracy"].item() == pytest.approx((logits.argmax(1) == label).mean())
    assert crit.classifier_head() is crit.head
    with pytest.raises(KeyError, match=r"columns.label=\[road_class, anchor\]"):
        crit(encoder, {"anchor": batch["anchor"]})


class _Batches(torch.utils.data.Dataset):
    def __init__(self, n):
        self.batches = [hand_batch(i) for i in range(n)]

    def __len__(self):
        return len(self.batches)

    def __getitem__(self, i):
        b = self.batches[i]
        return {"anchor": b["anchor"], "target": b["target"]}


def _fit(module, steps):
    trainer = L.Trainer(
        max_steps=steps,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        accelerator="cpu",
    )
    trainer.fit(module, DataLoader(_Batches(steps), batch_size=None))


@pytest.mark.parametrize("freeze", [True, False])
def test_freeze_encoder_trains_only_the_decoder_and_keeps_batch_norm_stats(
    freeze, one_torch_thread
):
    torch.manual_seed(0)
    encoder = TinyEncoder(norm=True)
    decoder = BEVDecoder(D, S, base_channels=32)
    module = EncoderPretrainModule(
        encoder,
        ReconstructionCriterion(decoder),
        lambda p: torch.optim.Adam(p, lr=1e-2),
        lr_final_factor=1.0,
        freeze_encoder=freeze,
    )
    enc_before = {k: v.clone() for k, v in encoder.state_dict().items()}
    dec_before = {k: v.clone() for k, v in decoder.state_dict().items()}
    _fit(module, 5)
    enc_same = all(torch.equal(v, enc_before[k]) for k, v in encoder.state_dict().items())
    dec_same = all(torch.equal(v, dec_before[k]) for k, v in decoder.state_dict().items())
    assert enc_same == freeze and not dec_same
    bn = encoder.body[1]
    assert torch.equal(bn.running_mean, enc_before["body.1.running_mean"]) == freeze
    trained = {
        id(p) for g in module.configure_optimizers()["optimizer"].param_groups for p in g["params"]
    }
    assert any(id(p) in trained for p in encoder.parameters()) != freeze
    module.train()
    assert encoder.training != freeze and decoder.training


def test_freeze_encoder_needs_a_criterion_with_parameters():
    from navlab.pretrain import TripletCriterion

    with pytest.raises(ValueError, match="freeze_encoder: TripletCriterion has no parameters"):
        EncoderPretrainModule(
            TinyEncoder(), TripletCriterion(), torch.optim.Adam, freeze_encoder=True
        )


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    root = tmp_path_factory.mktemp("fpv_bev")
    record_fpv_bev(
        root / "train",
        num_frames=300,
        town_seeds=[0],
        fpv_size=36,
        bev_size=32,
        town_kwargs={"size": [3, 3], "tile_m": 12.0},
        episode_s=3.0,
        progress=False,
    )
    return root


def _training_batch(root, sampler):
    dm = FPVBEVDataModule(
        root,
        sampler,
        batch_size=24,
        val_fraction=0.0,
        seed=0,
        columns={"target": ("bev", "anchor"), "label": ("road_class", "anchor")},
    )
    dm.setup()
    return dm.train_set[0]


@pytest.mark.parametrize("kind", ["contrastive", "vae"])
def test_a_short_fit_raises_the_training_batch_iou(recorded, kind, one_torch_thread):
    torch.manual_seed(0)
    encoder = TinyEncoder(dim=32)
    if kind == "contrastive":
        crit = BEVContrastiveCriterion(BEVDecoder(32, 32, base_channels=32), beta=0.1)
        batch = _training_batch(recorded, partial(TCNSampler, pos_distance=4))
    else:
        crit = VAECriterion(32, latent_dim=8, bev_size=32, base_channels=32, beta=0.01)
        batch = _training_batch(recorded, UniformSampler)
    opt = torch.optim.Adam([*encoder.parameters(), *crit.parameters()], lr=3e-3)
    with torch.no_grad():
        before = crit(encoder, batch)
    for _ in range(60):
        opt.zero_grad()
        crit(encoder, batch)["loss"].backward()
        opt.step()
    with torch.no_grad():
        after = crit(encoder, batch)
    assert after["loss"] < before["loss"]
    assert after["iou"] > before["iou"] + 0.2, (before["iou"], after["iou"])
