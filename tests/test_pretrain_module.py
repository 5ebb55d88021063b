import lightning as L
import torch
from torch.utils.data import DataLoader

from navlab.encoders import BEVDecoder, NatureCNN
from navlab.pretrain import EncoderPretrainModule, ReconstructionCriterion, TripletCriterion


class _Batches(torch.utils.data.Dataset):
    """Noisy bright or dark images; the binary target map (16x16) says which."""

    def __init__(self, n: int) -> None:
        g = torch.Generator().manual_seed(0)
        bright = torch.rand(n, 8, generator=g) < 0.5
        noise = torch.randint(0, 100, (n, 8, 1, 84, 84), generator=g)
        self.images = (noise + 155 * bright[..., None, None, None]).to(torch.uint8)
        self.targets = bright[..., None, None, None].expand(n, 8, 1, 16, 16)

    def __len__(self) -> int:
        return len(self.images)

    def __getitem__(self, i):
        return {"anchor": self.images[i], "target": self.targets[i].to(torch.uint8)}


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
    return trainer


def test_reconstruction_trains_encoder_and_decoder_together():
    L.seed_everything(0)
    decoder = BEVDecoder(embedding_dim=32, bev_size=16)
    module = EncoderPretrainModule(
        NatureCNN(in_channels=1, embedding_dim=32),
        ReconstructionCriterion(decoder),
        lambda p: torch.optim.Adam(p, lr=1e-3),
        lr_final_factor=1.0,
    )
    before = {k: v.clone() for k, v in module.state_dict().items()}
    batch = _Batches(1)[0]
    with torch.no_grad():
        start = module.criterion(module.encoder, batch)["loss"]
    _fit(module, 40)
    with torch.no_grad():
        end = module.criterion(module.encoder, batch)["loss"]
    assert end < start
    changed = {k for k, v in module.state_dict().items() if not torch.equal(v, before[k])}
    assert any(k.startswith("criterion.decoder.") for k in changed)
    assert any(k.startswith("encoder.") for k in changed)


def test_learning_rate_decays_linearly_to_the_final_factor():
    seen = []

    class Spy(L.Callback):
        def on_train_batch_start(self, trainer, *args):
            seen.append(trainer.optimizers[0].param_groups[0]["lr"])

    module = EncoderPretrainModule(
        NatureCNN(in_channels=1, embedding_dim=8),
        ReconstructionCriterion(BEVDecoder(embedding_dim=8, bev_size=16)),
        lambda p: torch.optim.SGD(p, lr=1.0),
        lr_final_factor=0.2,
    )
    trainer = L.Trainer(
        max_steps=5,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        accelerator="cpu",
        callbacks=[Spy()],
    )
    trainer.fit(module, DataLoader(_Batches(5), batch_size=None))
    # lr(step) = 1 - (1 - 0.2) * step / 5
    torch.testing.assert_close(torch.tensor(seen), torch.tensor([1.0, 0.84, 0.68, 0.52, 0.36]))


def test_triplet_criterion_embeds_the_three_keys_in_one_pass():
    calls = []
    encoder = NatureCNN(in_channels=1, embedding_dim=4)
    encoder.register_forward_hook(lambda m, i, o: calls.append(o.shape[0]))
    batch = {
        k: torch.zeros(3, 1, 84, 84, dtype=torch.uint8) for k in ("anchor", "positive", "negative")
    }
    batch["positive"] += 255
    terms = TripletCriterion("triplet", margin=0.5)(encoder, batch)
    assert calls == [9]
    z = encoder(torch.cat([batch[k] for k in ("anchor", "positive", "negative")]).float() / 255)
    a, p, n = z.chunk(3)
    torch.testing.assert_close(
        terms["loss"], TripletCriterion("triplet", margin=0.5).score(a, p, n)
    )
