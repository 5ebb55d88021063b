"""Tests for navlab.objectives: values against hand arithmetic or independent formulas,
gradients, numerical stability and argument errors."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F
from torch import distributions as D

from navlab.objectives import (
    bce_reconstruction_loss,
    contrastive_loss,
    contrastive_reconstruction_loss,
    elbo_loss,
    info_nce_loss,
    mdn_nll,
    soft_nearest_neighbor_loss,
    triplet_loss,
    vip_loss,
)

f64 = torch.float64


def t(values, **kwargs) -> torch.Tensor:
    """float64 leaf tensor that records gradients."""
    return torch.tensor(values, dtype=f64, requires_grad=True, **kwargs)


def randn(*shape: int, seed: int = 0) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(*shape, generator=gen, dtype=f64).requires_grad_()


def grads_of(loss: torch.Tensor, *inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
    grads = torch.autograd.grad(loss, inputs, allow_unused=False)
    for g in grads:
        assert torch.isfinite(g).all()
    return grads


# --------------------------------------------------------------------------- triplet


def test_triplet_euclidean_uses_squared_distance():
    # Triplet 1: d_pos = 1, d_neg = 4 -> 1 - 4 + 1 < 0 -> 0.
    # Triplet 2: d_pos = |(0,0)-(0,2)|^2 = 4, d_neg = |(0,0)-(1,0)|^2 = 1 -> 4 - 1 + 1 = 4.
    # Mean = 2 (the plain-distance version would give (2 - 1 + 1) / 2 = 1).
    a, p, n = t([[0.0, 0.0], [0.0, 0.0]]), t([[1.0, 0.0], [0.0, 2.0]]), t([[2.0, 0.0], [1.0, 0.0]])
    loss = triplet_loss(a, p, n, margin=1.0)
    assert loss.item() == pytest.approx(2.0)

    ga, gp, gn = grads_of(loss, a, p, n)
    # Satisfied triplet: no gradient at all.
    assert torch.equal(ga[0], torch.zeros(2, dtype=f64))
    assert torch.equal(gp[0], torch.zeros(2, dtype=f64))
    assert torch.equal(gn[0], torch.zeros(2, dtype=f64))
    # Active triplet, divided by B = 2: d/da = 2(n - p)/2, d/dp = (p - a), d/dn = (a - n).
    torch.testing.assert_close(ga[1], torch.tensor([1.0, -2.0], dtype=f64))
    torch.testing.assert_close(gp[1], torch.tensor([0.0, 2.0], dtype=f64))
    torch.testing.assert_close(gn[1], torch.tensor([-1.0, 0.0], dtype=f64))


def test_triplet_cosine_is_scale_invariant():
    # cos(a, p) = 1/sqrt(2), cos(a, n) = 0 -> (1 - 1/sqrt(2)) - 1 + 1 = 1 - 1/sqrt(2).
    a, p, n = t([[1.0, 0.0]]), t([[1.0, 1.0]]), t([[0.0, 1.0]])
    expected = 1.0 - 1.0 / math.sqrt(2.0)
    assert triplet_loss(a, p, n, distance="cosine").item() == pytest.approx(expected)
    scaled = triplet_loss(5.0 * a, 0.1 * p, 3.0 * n, distance="cosine")
    assert scaled.item() == pytest.approx(expected)
    (ga,) = grads_of(scaled, a)
    # A scale-invariant loss has no gradient along the anchor itself.
    assert ga[0, 0].item() == pytest.approx(0.0, abs=1e-12)
    assert ga[0, 1].item() != 0.0


def test_triplet_matches_independent_formula_and_gradcheck():
    a, p, n = randn(6, 4, seed=1), randn(6, 4, seed=2), randn(6, 4, seed=3)
    rows = list(zip(a.tolist(), p.tolist(), n.tolist(), strict=True))

    def sq(u, v):
        return sum((x - y) ** 2 for x, y in zip(u, v, strict=True))

    def cos(u, v):
        return sum(x * y for x, y in zip(u, v, strict=True)) / math.hypot(*u) / math.hypot(*v)

    ref = sum(max(0.0, sq(ra, rp) - sq(ra, rn) + 0.5) for ra, rp, rn in rows) / 6
    assert triplet_loss(a, p, n, margin=0.5).item() == pytest.approx(ref)
    # (1 - cos_ap) - (1 - cos_an) + margin
    ref_cos = sum(max(0.0, cos(ra, rn) - cos(ra, rp) + 0.3) for ra, rp, rn in rows) / 6
    got = triplet_loss(a, p, n, margin=0.3, distance="cosine")
    assert got.item() == pytest.approx(ref_cos)
    for distance in ("euclidean", "cosine"):
        assert torch.autograd.gradcheck(
            lambda a, p, n, d=distance: triplet_loss(a, p, n, margin=0.5, distance=d), (a, p, n)
        )


@pytest.mark.parametrize("distance", ["euclidean", "cosine"])
def test_triplet_stable_on_identical_and_zero_embeddings(distance):
    # All distances equal -> loss = margin; zero vectors have cosine 0 to everything.
    for value in (0.0, 1.0):
        x = torch.full((3, 4), value, dtype=f64, requires_grad=True)
        loss = triplet_loss(x, x, x, margin=0.7, distance=distance)
        assert loss.item() == pytest.approx(0.7)
        grads_of(loss, x)


def test_triplet_argument_errors():
    x = torch.zeros(2, 3)
    with pytest.raises(ValueError, match="distance must be 'euclidean' or 'cosine'"):
        triplet_loss(x, x, x, distance="manhattan")
    with pytest.raises(ValueError, match="triplet_loss: expected equal shapes"):
        triplet_loss(x, torch.zeros(2, 4), x)
    with pytest.raises(ValueError, match=r"anchor must have shape \(B, D\)"):
        triplet_loss(torch.zeros(3), torch.zeros(3), torch.zeros(3))
    with pytest.raises(ValueError, match="margin must be >= 0"):
        triplet_loss(x, x, x, margin=-1.0)


# ----------------------------------------------------------------------- contrastive


def _contrastive_reference(emb, labels, pos_margin, neg_margin):
    """pytorch-metric-learning's formulation: ordered pairs, mean over non-zero losses."""
    pos, neg = [], []
    for i in range(len(labels)):
        for j in range(len(labels)):
            if i == j:
                continue
            d = math.dist(emb[i].tolist(), emb[j].tolist())
            if labels[i] == labels[j]:
                pos.append(max(0.0, d - pos_margin))
            else:
                neg.append(max(0.0, neg_margin - d))

    def avg_nonzero(xs):
        active = [x for x in xs if x > 0]
        return sum(active) / len(active) if active else 0.0

    return avg_nonzero(pos) + avg_nonzero(neg)


def test_contrastive_hand_computed():
    # labels 0 0 1 1. Positive pairs: (0,1) d = 1 -> 1; (2,3) d = 0.5 -> 0.5; mean 0.75.
    # Negative pairs (margin 1): (0,2) d = 0.5 -> 0.5; (0,3) d = 0 -> 1;
    # (1,2) d = sqrt(0.6^2 + 0.3^2) = sqrt(0.45) -> 1 - sqrt(0.45); (1,3) d = 1 -> 0, not counted.
    # Mean over the 3 non-zero: (2.5 - sqrt(0.45)) / 3.
    emb = t([[0.0, 0.0], [0.6, 0.8], [0.0, 0.5], [0.0, 0.0]])
    labels = torch.tensor([0, 0, 1, 1])
    loss = contrastive_loss(emb, labels)
    assert loss.item() == pytest.approx(0.75 + (2.5 - math.sqrt(0.45)) / 3)
    grads_of(loss, emb)


def test_contrastive_matches_pairwise_loop():
    emb = randn(7, 3, seed=4)
    labels = torch.tensor([0, 1, 0, 2, 1, 1, 2])
    for pos_margin, neg_margin in ((0.0, 1.0), (0.5, 2.5)):
        got = contrastive_loss(emb, labels, pos_margin=pos_margin, neg_margin=neg_margin)
        ref = _contrastive_reference(emb, labels, pos_margin, neg_margin)
        assert got.item() == pytest.approx(ref)
    assert torch.autograd.gradcheck(lambda e: contrastive_loss(e, labels), (emb,))


def test_contrastive_normalize_embeddings_option():
    emb = randn(5, 3, seed=5)
    labels = torch.tensor([0, 0, 1, 1, 2])
    unit = emb / emb.norm(dim=1, keepdim=True)
    got = contrastive_loss(emb, labels, normalize_embeddings=True)
    assert got.item() == pytest.approx(_contrastive_reference(unit, labels, 0.0, 1.0))


def test_contrastive_gradients_zero_when_satisfied_nonzero_when_active():
    labels = torch.tensor([0, 1])
    far = t([[0.0, 0.0], [2.0, 0.0]])  # negative pair beyond the margin, no positive pairs
    loss = contrastive_loss(far, labels)
    assert loss.item() == 0.0
    (g,) = grads_of(loss, far)
    assert torch.equal(g, torch.zeros_like(g))

    near = t([[0.0, 0.0], [0.5, 0.0]])  # L = 1 - |e0 - e1| -> dL/de0 = -(e0 - e1)/d = (1, 0)
    loss = contrastive_loss(near, labels)
    assert loss.item() == pytest.approx(0.5)
    (g,) = grads_of(loss, near)
    torch.testing.assert_close(g, torch.tensor([[1.0, 0.0], [-1.0, 0.0]], dtype=f64))


def test_contrastive_identical_embeddings_finite():
    # d = 0 everywhere: positive pairs cost 0, negative pairs cost neg_margin = 1.
    emb = torch.ones(4, 3, dtype=f64, requires_grad=True)
    loss = contrastive_loss(emb, torch.tensor([0, 0, 1, 1]))
    assert loss.item() == pytest.approx(1.0)
    (g,) = grads_of(loss, emb)
    assert torch.equal(g, torch.zeros_like(g))  # zero subgradient at d = 0


def test_contrastive_argument_errors():
    emb = torch.zeros(3, 2)
    with pytest.raises(ValueError, match="labels has 2 entries but embeddings has 3 rows"):
        contrastive_loss(emb, torch.tensor([0, 1]))
    with pytest.raises(ValueError, match=r"labels must have shape \(N,\)"):
        contrastive_loss(emb, torch.zeros(3, 1))
    with pytest.raises(ValueError, match="at least 2 rows"):
        contrastive_loss(torch.zeros(1, 2), torch.tensor([0]))
    with pytest.raises(ValueError, match="neg_margin"):
        contrastive_loss(emb, torch.tensor([0, 1, 1]), pos_margin=2.0, neg_margin=1.0)


# ----------------------------------------------------------------------------- InfoNCE


def _info_nce_reference(anchor, positive, negatives, temperature):
    """Per-anchor -log(e^{s+/T} / (e^{s+/T} + sum_k e^{s_k/T})) with explicit loops."""
    total = 0.0
    for b in range(len(anchor)):
        s_pos = F.cosine_similarity(anchor[b], positive[b], dim=0).item() / temperature
        s_neg = [
            F.cosine_similarity(anchor[b], neg, dim=0).item() / temperature for neg in negatives[b]
        ]
        total += -math.log(math.exp(s_pos) / (math.exp(s_pos) + sum(map(math.exp, s_neg))))
    return total / len(anchor)


def test_info_nce_hand_computed():
    # cos+ = 1, cos- = 0, T = 1: -log(e / (e + 1)) = log(1 + e^-1).
    loss = info_nce_loss(t([[1.0, 0.0]]), t([[2.0, 0.0]]), t([[0.0, 3.0]]), temperature=1.0)
    assert loss.item() == pytest.approx(math.log1p(math.exp(-1.0)))


def test_info_nce_per_anchor_and_shared_negatives():
    a, p, n = randn(4, 5, seed=6), randn(4, 5, seed=7), randn(4, 3, 5, seed=8)
    got = info_nce_loss(a, p, n, temperature=0.5)
    assert got.item() == pytest.approx(_info_nce_reference(a, p, n, 0.5))
    shared = n[0]
    got_shared = info_nce_loss(a, p, shared, temperature=0.5)
    assert got_shared.item() == pytest.approx(_info_nce_reference(a, p, [shared] * 4, 0.5))
    assert torch.autograd.gradcheck(lambda a, p, n: info_nce_loss(a, p, n), (a, p, n))


def test_info_nce_in_batch_equals_diagonal_cross_entropy():
    a, p = randn(5, 4, seed=9), randn(5, 4, seed=10)
    cos = F.cosine_similarity(a[:, None, :], p[None, :, :], dim=-1)  # (B, B)
    ref = F.cross_entropy(cos / 0.2, torch.arange(5))
    got = info_nce_loss(a, p, temperature=0.2)
    torch.testing.assert_close(got, ref)
    ga, gp = grads_of(got, a, p)
    assert (ga.abs() > 0).all() and (gp.abs() > 0).all()
    # Cosine similarity ignores scale, so the gradient is orthogonal to each anchor.
    torch.testing.assert_close((ga * a).sum(dim=1), torch.zeros(5, dtype=f64))


@pytest.mark.parametrize("value", [0.0, 1.0])
def test_info_nce_stable_on_identical_and_zero_embeddings(value):
    # Every logit is equal, so the loss is log(1 + K) with K = 3.
    x = torch.full((2, 4), value, dtype=f64, requires_grad=True)
    negs = torch.full((2, 3, 4), value, dtype=f64, requires_grad=True)
    loss = info_nce_loss(x, x, negs)
    assert loss.item() == pytest.approx(math.log(4.0))
    grads_of(loss, x, negs)


def test_info_nce_argument_errors():
    a = torch.zeros(3, 4)
    with pytest.raises(ValueError, match=r"negatives must have shape \(3, K, 4\) or \(K, 4\)"):
        info_nce_loss(a, a, torch.zeros(2, 5, 4))
    with pytest.raises(ValueError, match="negatives must have shape"):
        info_nce_loss(a, a, torch.zeros(5, 3))
    with pytest.raises(ValueError, match="in-batch negatives need a batch of at least 2"):
        info_nce_loss(torch.zeros(1, 4), torch.zeros(1, 4))
    with pytest.raises(ValueError, match="temperature must be > 0"):
        info_nce_loss(a, a, temperature=0.0)
    with pytest.raises(ValueError, match="info_nce_loss: expected equal shapes"):
        info_nce_loss(a, torch.zeros(3, 5))


# -------------------------------------------------------------- soft nearest neighbour


def _snn_reference(emb, labels, temperature):
    terms = []
    for i in range(len(labels)):
        w = {
            j: math.exp(
                -sum((x - y) ** 2 for x, y in zip(emb[i], emb[j], strict=True)) / temperature
            )
            for j in range(len(labels))
            if j != i
        }
        num = sum(v for j, v in w.items() if labels[i] == labels[j])
        if any(labels[i] == labels[j] for j in w):
            terms.append(-math.log(num / sum(w.values())))
    return sum(terms) / len(terms)


def test_snn_hand_computed_excludes_rows_without_partner():
    # Points 0, 1, 2 with labels 0, 0, 1 and T = 1 (d = squared distance):
    # row 0: -log(e^-1 / (e^-1 + e^-4)) = log(1 + e^-3); row 1: -log(e^-1 / 2e^-1) = log 2;
    # row 2 has no same-label partner and is left out -> mean of the two.
    emb = t([[0.0], [1.0], [2.0]])
    loss = soft_nearest_neighbor_loss(emb, torch.tensor([0, 0, 1]))
    assert loss.item() == pytest.approx((math.log1p(math.exp(-3.0)) + math.log(2.0)) / 2)
    grads_of(loss, emb)


def test_snn_matches_loop_and_gradcheck():
    emb = randn(6, 3, seed=11)
    labels = torch.tensor([0, 1, 0, 1, 1, 2])
    rows = emb.tolist()
    for temperature in (0.5, 2.0):
        got = soft_nearest_neighbor_loss(emb, labels, temperature=temperature)
        assert got.item() == pytest.approx(_snn_reference(rows, labels.tolist(), temperature))
    assert torch.autograd.gradcheck(lambda e: soft_nearest_neighbor_loss(e, labels), (emb,))


def test_snn_stable_for_identical_and_far_apart_embeddings():
    # Identical rows, labels 0 0 1 1: one partner among three others -> log 3.
    same = torch.ones(4, 2, dtype=f64, requires_grad=True)
    loss = soft_nearest_neighbor_loss(same, torch.tensor([0, 0, 1, 1]))
    assert loss.item() == pytest.approx(math.log(3.0))
    grads_of(loss, same)
    # Squared distances of 1e4 .. 3.6e5 underflow exp() for every pair. Rows 0, 1, 3 have a
    # nearest neighbour of their own label (loss ~ 0); row 2 (x = 300) has its partner at
    # d = 9e4 but x = 100 at d = 4e4: -log(e^-9e4 / (2 e^-9e4 + e^-4e4)) = log(2 + e^5e4) ~ 5e4.
    far = torch.tensor([[0.0], [100.0], [300.0], [600.0]], requires_grad=True)
    loss = soft_nearest_neighbor_loss(far, torch.tensor([0, 0, 1, 1]))
    assert loss.item() == pytest.approx(5e4 / 4, rel=1e-6)
    grads_of(loss, far)


def test_snn_argument_errors():
    with pytest.raises(ValueError, match="no label occurs twice"):
        soft_nearest_neighbor_loss(torch.zeros(3, 2), torch.tensor([0, 1, 2]))
    with pytest.raises(ValueError, match="temperature must be > 0"):
        soft_nearest_neighbor_loss(torch.zeros(2, 2), torch.tensor([0, 0]), temperature=-1.0)
    with pytest.raises(ValueError, match="labels has 3 entries"):
        soft_nearest_neighbor_loss(torch.zeros(2, 2), torch.tensor([0, 0, 1]))


# ----------------------------------------------------------- reconstruction and ELBO


def _bce_reference(logits, target):
    """Per-element -[y log(x) + (1 - y) log(1 - x)] with x = sigmoid(logits), eq. 2.1."""
    x = torch.sigmoid(logits)
    return -(target * torch.log(x) + (1 - target) * torch.log(1 - x))


def test_bce_hand_computed_and_gradient():
    # BCE(logit 0, y 1) = log 2; BCE(logit 2, y 0) = log(1 + e^2); mean over the 2 elements.
    logits = t([[[[0.0, 2.0]]]])
    target = torch.tensor([[[[1.0, 0.0]]]], dtype=f64)
    loss = bce_reconstruction_loss(logits, target)
    assert loss.item() == pytest.approx((math.log(2.0) + math.log1p(math.exp(2.0))) / 2)
    (g,) = grads_of(loss, logits)
    torch.testing.assert_close(g, (torch.sigmoid(logits) - target).detach() / 2)


def test_bce_reductions_match_reference():
    logits = randn(2, 1, 3, 3, seed=12)
    target = (randn(2, 1, 3, 3, seed=13) > 0).to(f64)
    per = _bce_reference(logits, target)
    torch.testing.assert_close(bce_reconstruction_loss(logits, target), per.mean())
    torch.testing.assert_close(
        bce_reconstruction_loss(logits, target, reduction="sample_sum"), per.sum((1, 2, 3)).mean()
    )
    # A bool BEV is accepted as the target.
    torch.testing.assert_close(bce_reconstruction_loss(logits, target.bool()), per.mean())


def test_bce_stable_for_saturated_logits():
    logits = torch.tensor([[[[1e4, -1e4]]]], requires_grad=True)
    assert bce_reconstruction_loss(logits, torch.tensor([[[[1.0, 0.0]]]])).item() == 0.0
    wrong = bce_reconstruction_loss(logits, torch.tensor([[[[0.0, 1.0]]]]))
    assert wrong.item() == pytest.approx(1e4)  # the naive log(sigmoid) form gives inf
    grads_of(wrong, logits)


def test_bce_argument_errors():
    with pytest.raises(ValueError, match="bce_reconstruction_loss: expected equal shapes"):
        bce_reconstruction_loss(torch.zeros(1, 1, 4, 4), torch.zeros(1, 1, 4, 3))
    with pytest.raises(ValueError, match="reduction must be 'mean' or 'sample_sum'"):
        bce_reconstruction_loss(torch.zeros(1, 1, 2, 2), torch.zeros(1, 1, 2, 2), reduction="sum")


def test_elbo_matches_torch_distributions():
    logits, mu, logvar = randn(3, 1, 4, 4, seed=14), randn(3, 5, seed=15), randn(3, 5, seed=16)
    target = (randn(3, 1, 4, 4, seed=17) > 0).to(f64)
    recon = -D.Bernoulli(logits=logits).log_prob(target).sum((1, 2, 3))
    kl = D.kl_divergence(D.Normal(mu, torch.exp(0.5 * logvar)), D.Normal(0.0, 1.0)).sum(1)
    for beta in (1.0, 0.25):
        got = elbo_loss(logits, target, mu, logvar, beta=beta)
        torch.testing.assert_close(got, (recon + beta * kl).mean())
    assert torch.autograd.gradcheck(
        lambda lo, m, lv: elbo_loss(lo, target, m, lv, beta=0.5), (logits, mu, logvar)
    )


def test_elbo_kl_gradient_and_prior_match():
    logits = torch.zeros(2, 1, 2, 2, dtype=f64)
    target = torch.ones(2, 1, 2, 2, dtype=f64)
    mu, logvar = torch.zeros(2, 3, dtype=f64, requires_grad=True), torch.zeros(2, 3, dtype=f64)
    # Posterior = prior -> KL = 0; reconstruction = 4 pixels * log 2 per sample.
    loss = elbo_loss(logits, target, mu, logvar)
    assert loss.item() == pytest.approx(4 * math.log(2.0))
    (g,) = grads_of(loss, mu)
    assert torch.equal(g, torch.zeros_like(g))
    mu2 = t([[1.0, -2.0, 0.0], [0.5, 0.0, 0.0]])
    (g,) = grads_of(elbo_loss(logits, target, mu2, logvar, beta=2.0), mu2)
    # d/dmu of beta * mean_b (1/2 sum mu^2) = beta * mu / B.
    torch.testing.assert_close(g, 2.0 * mu2.detach() / 2)


def test_elbo_stable_at_zero_and_huge_variance():
    logits = torch.zeros(1, 1, 2, 2)
    target = torch.zeros(1, 1, 2, 2)
    mu = torch.zeros(1, 2, requires_grad=True)
    for extreme in (-math.inf, -1e4, 1e4):
        logvar = torch.full((1, 2), extreme, requires_grad=True)
        loss = elbo_loss(logits, target, mu, logvar)
        assert torch.isfinite(loss)
        grads_of(loss, mu, logvar)


def test_elbo_argument_errors():
    x = torch.zeros(2, 1, 2, 2)
    with pytest.raises(ValueError, match="elbo_loss: expected equal shapes"):
        elbo_loss(x, x, torch.zeros(2, 3), torch.zeros(2, 4))
    with pytest.raises(ValueError, match=r"mu must have shape \(B, Z\) with B = 2"):
        elbo_loss(x, x, torch.zeros(3, 4), torch.zeros(3, 4))
    with pytest.raises(ValueError, match="beta must be >= 0"):
        elbo_loss(x, x, torch.zeros(2, 4), torch.zeros(2, 4), beta=-0.1)


def test_contrastive_reconstruction_combines_both_terms():
    logits = randn(3, 1, 2, 2, seed=18)
    target = (randn(3, 1, 2, 2, seed=19) > 0).to(f64)
    a, p, n = randn(3, 4, seed=20), randn(3, 4, seed=21), randn(3, 2, 4, seed=22)
    got = contrastive_reconstruction_loss(logits, target, a, p, n, beta=0.3, temperature=0.5)
    ref = _bce_reference(logits, target).mean().item() + 0.3 * _info_nce_reference(a, p, n, 0.5)
    assert got.item() == pytest.approx(ref)
    gl, ga = grads_of(got, logits, a)
    assert (gl.abs() > 0).all() and (ga.abs() > 0).any()
    # beta = 0 leaves only the reconstruction: the embeddings get exactly zero gradient.
    only_recon = contrastive_reconstruction_loss(logits, target, a, p, beta=0.0)
    (ga,) = grads_of(only_recon, a)
    assert torch.equal(ga, torch.zeros_like(ga))
    with pytest.raises(ValueError, match="beta must be >= 0"):
        contrastive_reconstruction_loss(logits, target, a, p, beta=-1.0)


# --------------------------------------------------------------------------------- VIP


def test_vip_hand_computed():
    # D = 1, goal 0: V(o_0) = -2, V(o_t) = -1, V(o_t+1) = -0.5, gamma = 0.5, r = -1.
    # Start term 0.5 * 2 = 1; x = -(-1 + 0.5 * -0.5 + 1) = 0.25; log(eps + e^0.25).
    start, now, nxt, goal = t([[2.0]]), t([[1.0]]), t([[0.5]]), t([[0.0]])
    assert vip_loss(start, now, nxt, goal, gamma=0.5, eps=0.0).item() == pytest.approx(1.25)
    with_eps = vip_loss(start, now, nxt, goal, gamma=0.5, eps=1e-3)
    assert with_eps.item() == pytest.approx(1.0 + math.log(1e-3 + math.exp(0.25)))


def test_vip_matches_direct_formula_and_reward_option():
    s0, st, st1, g = (randn(5, 3, seed=k) for k in range(23, 27))
    reward = torch.tensor([-1.0, -1.0, 0.0, -1.0, 0.0], dtype=f64)

    def direct(r):
        v = lambda x: -torch.norm(x - g, dim=-1)  # noqa: E731
        inner = torch.mean(torch.exp(-(r + 0.9 * v(st1) - v(st))))
        return (1 - 0.9) * (-v(s0)).mean() + torch.log(1e-8 + inner)

    torch.testing.assert_close(vip_loss(s0, st, st1, g, gamma=0.9), direct(-torch.ones(5)))
    torch.testing.assert_close(vip_loss(s0, st, st1, g, gamma=0.9, reward=reward), direct(reward))
    assert torch.autograd.gradcheck(lambda *x: vip_loss(*x, gamma=0.9), (s0, st, st1, g))


def test_vip_start_gradient_vanishes_at_gamma_one():
    s0, st, st1, g = (randn(4, 3, seed=k) for k in range(27, 31))
    gs0, gst = grads_of(vip_loss(s0, st, st1, g, gamma=1.0), s0, st)
    assert torch.equal(gs0, torch.zeros_like(gs0))
    assert (gst.abs() > 0).any()
    (gs0,) = grads_of(vip_loss(s0, st, st1, g, gamma=0.5), s0)
    assert (gs0.abs() > 0).all()


def test_vip_stable_without_overflow_and_at_the_goal():
    # phi_t at the goal, phi_t+1 1000 away: x = -(-1 + 0.5 * -1000 - 0) = 501 for sample 0,
    # x = 1 for sample 1 (everything at the goal); exp(501) overflows float32.
    goal = torch.zeros(2, 1)
    start = torch.zeros(2, 1, requires_grad=True)
    now = torch.zeros(2, 1, requires_grad=True)
    nxt = torch.tensor([[1000.0], [0.0]], requires_grad=True)
    loss = vip_loss(start, now, nxt, goal, gamma=0.5)
    expected = math.log(math.exp(501.0 - 501.0) + math.exp(1.0 - 501.0)) + 501.0 - math.log(2.0)
    assert loss.item() == pytest.approx(expected, rel=1e-6)
    grads_of(loss, start, now, nxt)  # phi == phi_goal: norm at 0 must not give nan
    identical = torch.ones(3, 2, requires_grad=True)
    loss = vip_loss(identical, identical, identical, identical)
    assert loss.item() == pytest.approx(math.log(1e-8 + math.e))  # V = 0 and x = 1
    grads_of(loss, identical)


def test_vip_argument_errors():
    x = torch.zeros(2, 3)
    with pytest.raises(ValueError, match="vip_loss: expected equal shapes"):
        vip_loss(x, x, torch.zeros(2, 4), x)
    with pytest.raises(ValueError, match=r"gamma must lie in \[0, 1\]"):
        vip_loss(x, x, x, x, gamma=1.5)
    with pytest.raises(ValueError, match="eps must be >= 0"):
        vip_loss(x, x, x, x, eps=-1.0)
    with pytest.raises(ValueError, match=r"reward must have shape \(2,\)"):
        vip_loss(x, x, x, x, reward=torch.zeros(3))


# --------------------------------------------------------------------------------- MDN


def _mdn_reference(pi_logits, mu, log_sigma, target):
    mixture = D.MixtureSameFamily(
        D.Categorical(logits=pi_logits), D.Independent(D.Normal(mu, log_sigma.exp()), 1)
    )
    return -mixture.log_prob(target).mean()


def test_mdn_hand_computed():
    # One standard normal component at the target: -log N(0; 0, 1) = log(2 pi) / 2; two equal
    # components with equal weights give the same mixture.
    half_log_2pi = 0.5 * math.log(2 * math.pi)
    zeros = torch.zeros(1, 1, 1, dtype=f64)
    assert mdn_nll(torch.zeros(1, 1), zeros, zeros, torch.zeros(1, 1)).item() == pytest.approx(
        half_log_2pi
    )
    two = torch.zeros(1, 2, 1, dtype=f64)
    assert mdn_nll(torch.zeros(1, 2), two, two, torch.zeros(1, 1)).item() == pytest.approx(
        half_log_2pi
    )


@pytest.mark.parametrize("lead", [(4,), (2, 3)])
def test_mdn_matches_torch_distributions(lead):
    k, d = 3, 2
    pi, mu = randn(*lead, k, seed=31), randn(*lead, k, d, seed=32)
    log_sigma, target = 0.5 * randn(*lead, k, d, seed=33), randn(*lead, d, seed=34)
    got = mdn_nll(pi, mu, log_sigma, target)
    torch.testing.assert_close(got, _mdn_reference(pi, mu, log_sigma, target))
    assert torch.autograd.gradcheck(mdn_nll, (pi, mu, log_sigma, target))


def test_mdn_collapsed_variance_is_finite_and_clamped():
    pi, mu, target = randn(2, 2, seed=35), randn(2, 2, 3, seed=36), randn(2, 3, seed=37)
    log_sigma = torch.zeros(2, 2, 3, dtype=f64)
    log_sigma[0] = -math.inf
    log_sigma[1, 0] = -20.0
    log_sigma.requires_grad_()
    loss = mdn_nll(pi, mu, log_sigma, target)
    assert torch.isfinite(loss)
    _, _, g_sigma = grads_of(loss, pi, mu, log_sigma)
    # Entries below the clamp get no gradient; unclamped ones do.
    assert torch.equal(g_sigma[0], torch.zeros_like(g_sigma[0]))
    assert torch.equal(g_sigma[1, 0], torch.zeros_like(g_sigma[1, 0]))
    assert (g_sigma[1, 1].abs() > 0).all()
    # Clamping at -7 equals evaluating the mixture with log_sigma = -7 there.
    clamped = log_sigma.detach().clamp_min(-7.0)
    torch.testing.assert_close(loss, _mdn_reference(pi, mu, clamped, target))


def test_mdn_argument_errors():
    pi, mu, target = torch.zeros(2, 3), torch.zeros(2, 3, 4), torch.zeros(2, 4)
    with pytest.raises(ValueError, match="mdn_nll: expected equal shapes"):
        mdn_nll(pi, mu, torch.zeros(2, 3, 5), target)
    with pytest.raises(ValueError, match=r"mu must have shape \(2, 3\) \+ \(D,\)"):
        mdn_nll(pi, torch.zeros(2, 2, 4), torch.zeros(2, 2, 4), target)
    with pytest.raises(ValueError, match=r"target must have shape \(2, 4\)"):
        mdn_nll(pi, mu, mu, torch.zeros(2, 5))
    with pytest.raises(ValueError, match=r"pi_logits must have shape \(B, K\) or \(B, T, K\)"):
        mdn_nll(torch.zeros(3), torch.zeros(3, 4), torch.zeros(3, 4), torch.zeros(4))
