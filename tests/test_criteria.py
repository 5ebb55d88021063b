import pytest
import torch

from navlab.pretrain import TripletCriterion
from navlab.pretrain.criteria import LOSSES


def _triplets(b=6, d=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    a = torch.randn(b, d, generator=g)
    return a, a + 0.1 * torch.randn(b, d, generator=g), torch.randn(b, d, generator=g)


def test_triplet_matches_eq_3_1():
    a, p, n = _triplets()
    expected = torch.relu(((a - p) ** 2).sum(1) - ((a - n) ** 2).sum(1) + 0.5).mean()
    got = TripletCriterion("triplet", margin=0.5).score(a, p, n)
    torch.testing.assert_close(got, expected)


def test_contrastive_groups_anchor_with_its_positive():
    # Anchor i == positive i, and negatives far apart from everything: every positive pair costs
    # 0 and every negative pair is beyond the margin, so the loss is exactly 0.
    a = torch.eye(4) * 10
    n = -torch.eye(4) * 10
    assert TripletCriterion("contrastive").score(a, a.clone(), n).item() == 0.0
    # Swapping positives and negatives makes the positive pairs far: a large loss.
    assert TripletCriterion("contrastive").score(a, n, a.clone()).item() > 1.0


@pytest.mark.parametrize("loss", LOSSES)
def test_every_loss_prefers_true_positives(loss):
    a, p, n = _triplets(b=16, d=16, seed=3)
    crit = TripletCriterion(loss)
    assert crit.score(a, p, n) < crit.score(a, n, p)


@pytest.mark.parametrize("loss", LOSSES)
def test_every_loss_has_gradients(loss):
    a, p, n = (x.requires_grad_() for x in _triplets(b=8, d=4, seed=4))
    TripletCriterion(loss, margin=10.0).score(a, p, n).backward()
    for x in (a, p, n):
        assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0


def test_unknown_loss_names_the_key():
    with pytest.raises(ValueError, match="objective.criterion.loss"):
        TripletCriterion("hinge")


def test_groups_make_anchors_of_one_value_group_one_class():
    e = torch.tensor([[0.0, 0.0], [10.0, 0.0]])
    far = torch.tensor([[0.0, 50.0], [0.0, -50.0]])
    crit = TripletCriterion("contrastive")
    # Each triplet its own class: the two far-apart anchors are a satisfied negative pair.
    assert crit.score(e, e.clone(), far).item() == 0.0
    # One value group: the anchors 10 apart are now a positive pair and cost their distance.
    grouped = crit.score(e, e.clone(), far, group=torch.tensor([0, 0]))
    assert grouped.item() == pytest.approx(10.0)


def test_grouped_triplet_adds_the_cross_task_terms_of_eq_3_4():
    # Group 0: triplets 0 and 1 (two tasks at one value); triplet 2 alone in group 1.
    a = torch.tensor([[0.0, 0.0], [3.0, 0.0], [9.0, 9.0]])
    p = torch.tensor([[0.0, 1.0], [3.0, 1.0], [9.0, 8.0]])
    n = torch.tensor([[0.0, 2.0], [0.0, 0.5], [9.0, 0.0]])
    crit = TripletCriterion("triplet", margin=1.0)

    def hinge(i, j):  # anchor i against triplet j's positive and negative, squared L2
        d_pos, d_neg = (a[i] - p[j]).pow(2).sum(), (a[i] - n[j]).pow(2).sum()
        return max(float(d_pos - d_neg) + 1.0, 0.0)

    pairs = [(0, 0), (0, 1), (1, 0), (1, 1), (2, 2)]
    expected = sum(hinge(i, j) for i, j in pairs) / len(pairs)
    got = crit.score(a, p, n, group=torch.tensor([0, 0, 1]))
    assert got.item() == pytest.approx(expected)
    # Only the cross term (0, 1) is violated: 10 - 0.25 + 1 over 5 pairs.
    assert expected == pytest.approx(10.75 / 5)
    assert crit.score(a, p, n).item() == 0.0  # without groups: the three own triplets hold


def test_vip_criterion_is_the_vip_loss_of_the_four_embeddings():
    from navlab.encoders import NatureCNN
    from navlab.objectives import vip_loss
    from navlab.pretrain import VIPCriterion

    torch.manual_seed(0)
    encoder = NatureCNN(in_channels=1, embedding_dim=8)
    keys = ("start", "t", "t1", "goal")
    batch = {k: torch.randint(0, 256, (3, 1, 84, 84), dtype=torch.uint8) for k in keys}
    batch["reward"] = torch.tensor([-1.0, -1.0, 0.0])
    got = VIPCriterion(gamma=0.9)(encoder, batch)["loss"]
    z = [encoder(batch[k].float() / 255) for k in keys]
    torch.testing.assert_close(got, vip_loss(*z, gamma=0.9, reward=batch["reward"]))
