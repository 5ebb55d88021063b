"""Value probe, frozen-encoder embedding and the PCA plot."""

from __future__ import annotations

import struct

import numpy as np
import pytest
import torch
from torch import nn

from navlab.encoders import NatureCNN, to_float_image
from navlab.probes import embed_frames, pca, plot_embedding_pca, value_probe


def linear_data(rng, n: int, d: int, beta: np.ndarray, noise: float):
    x = rng.normal(size=(n, d))
    return x, x @ beta + 3.0 + noise * rng.normal(size=n)


def test_r2_matches_lstsq_with_intercept() -> None:
    rng = np.random.default_rng(0)
    beta = np.array([1.0, -2.0, 0.5])
    # Features on very different scales: scaling must not change the least-squares fit.
    scale = np.array([1e-3, 1.0, 1e3])
    x, y = linear_data(rng, 200, 3, beta, 1.0)
    tx, ty = linear_data(rng, 100, 3, beta, 1.0)
    got = value_probe(x * scale, y, tx * scale, ty, ridge=0.0)
    a = np.column_stack([x * scale, np.ones(len(x))])
    coef = np.linalg.lstsq(a, y, rcond=None)[0]
    pred = np.column_stack([tx * scale, np.ones(len(tx))]) @ coef
    r2 = 1 - np.sum((ty - pred) ** 2) / np.sum((ty - ty.mean()) ** 2)
    assert got["r2"] == pytest.approx(r2, abs=1e-10)
    assert got["mse"] == pytest.approx(np.mean((ty - pred) ** 2), rel=1e-10)
    np.testing.assert_allclose(got["weights"], coef[:3], rtol=1e-8)
    assert got["bias"] == pytest.approx(coef[3], rel=1e-8)


def test_ridge_is_relative_to_the_embedding_scale() -> None:
    rng = np.random.default_rng(5)
    x, y = linear_data(rng, 300, 4, np.array([1.0, -2.0, 0.5, 0.0]), 1.0)
    tx, ty = linear_data(rng, 100, 4, np.array([1.0, -2.0, 0.5, 0.0]), 1.0)
    for ridge in (0.0, 0.3, 30.0):
        base = value_probe(x, y, tx, ty, ridge=ridge)
        scaled = value_probe(1e3 * x, y, 1e3 * tx, ty, ridge=ridge)
        assert scaled["r2"] == pytest.approx(base["r2"], abs=1e-9)
        np.testing.assert_allclose(1e3 * scaled["weights"], base["weights"], rtol=1e-8)


def test_a_nearly_dead_feature_does_not_blow_up_held_out_predictions() -> None:
    # A unit active on one fit frame but on many held-out ones (a ReLU feature): standardised
    # on its own it would be scaled up ~45x and dominate the held-out predictions.
    rng = np.random.default_rng(6)
    x, y = linear_data(rng, 2000, 3, np.array([1.0, 1.0, 1.0]), 0.5)
    tx, ty = linear_data(rng, 500, 3, np.array([1.0, 1.0, 1.0]), 0.5)
    dead, tdead = np.zeros(len(x)), np.where(rng.random(len(tx)) < 0.5, 1.0, 0.0)
    dead[0] = 1.0
    y[0] += 3.0  # the one active frame happens to have a high value
    clean = value_probe(x, y, tx, ty, ridge=0.1)["r2"]
    got = value_probe(np.column_stack([x, dead]), y, np.column_stack([tx, tdead]), ty, ridge=0.1)
    assert got["r2"] > clean - 0.05


def test_r2_near_theoretical_value() -> None:
    # Var(x @ beta) = |beta|^2 = 4 with unit-variance features, noise variance 4: R^2 = 0.5.
    rng = np.random.default_rng(1)
    beta = np.array([2.0, 0.0, 0.0, 0.0, 0.0])
    x, y = linear_data(rng, 5000, 5, beta, 2.0)
    tx, ty = linear_data(rng, 5000, 5, beta, 2.0)
    out = value_probe(x, y, tx, ty)
    assert out["r2"] == pytest.approx(0.5, abs=0.03)
    assert out["mse"] == pytest.approx(4.0, rel=0.06)


def test_random_features_do_not_generalise() -> None:
    rng = np.random.default_rng(2)
    x, tx = rng.normal(size=(40, 10)), rng.normal(size=(2000, 10))
    y, ty = rng.normal(size=40), rng.normal(size=2000)
    # Fitting 10 noise features to 40 points overfits: held-out R^2 falls below 0.
    assert value_probe(x, y, tx, ty)["r2"] < 0.01


def test_ridge_matches_closed_form_and_shrinks() -> None:
    x = np.array([[1.0], [2.0], [4.0], [7.0]])
    y = np.array([1.0, 3.0, 2.0, 6.0])
    m, s = x.mean(), x.std()
    z = (x[:, 0] - m) / s
    for lam in (0.0, 0.5, 3.0):
        out = value_probe(x, y, x, y, ridge=lam)
        # One feature scaled to unit variance has z @ z / n == 1, so
        # w = mean(z * (y - mean(y))) / (1 + lam).
        w = np.mean(z * (y - y.mean())) / (1 + lam) / s
        assert out["weights"][0] == pytest.approx(w, rel=1e-12)
        assert out["bias"] == pytest.approx(y.mean() - m * w, rel=1e-12)
    rng = np.random.default_rng(3)
    x, y = linear_data(rng, 100, 4, np.array([1.0, 2.0, -1.0, 0.5]), 0.5)
    norms = [np.linalg.norm(value_probe(x, y, x, y, ridge=r)["weights"]) for r in (0, 1, 10, 1e6)]
    assert all(a > b for a, b in zip(norms, norms[1:], strict=False))
    assert norms[-1] < 1e-4 * norms[0]


def test_constant_feature_is_ignored() -> None:
    rng = np.random.default_rng(4)
    x, y = linear_data(rng, 50, 2, np.array([1.0, -1.0]), 0.1)
    with_const = np.column_stack([x, np.full(len(x), 5.0)])
    out = value_probe(with_const, y, with_const, y, ridge=0.0)
    assert out["weights"][2] == 0.0
    assert out["r2"] == pytest.approx(value_probe(x, y, x, y, ridge=0.0)["r2"], abs=1e-12)


def test_probe_errors() -> None:
    x, y = np.zeros((5, 3)), np.arange(5.0)
    with pytest.raises(ValueError, match="test_x: expected 3 features"):
        value_probe(x, y, np.zeros((5, 2)), y)
    with pytest.raises(ValueError, match=r"train_x, train_y: expected shapes \(N, D\) and \(N,\)"):
        value_probe(x, y[:4], x, y)
    with pytest.raises(ValueError, match=r"test_x, test_y: expected shapes"):
        value_probe(x, y, np.zeros(5), y)
    with pytest.raises(ValueError, match="test_y: all values are equal"):
        value_probe(x, y, x, np.ones(5))
    with pytest.raises(ValueError, match="ridge: expected >= 0"):
        value_probe(x, y, x, y, ridge=-1.0)
    with pytest.raises(ValueError, match="finite"):
        value_probe(np.full((5, 3), np.nan), y, x, y)


def test_embed_frames_equals_direct_forward() -> None:
    torch.manual_seed(0)
    encoder = NatureCNN(in_channels=2, embedding_dim=16)
    frames = torch.randint(0, 256, (10, 2, 84, 84), dtype=torch.uint8)
    got = embed_frames(encoder, frames.numpy(), batch_size=3)
    with torch.no_grad():
        want = encoder(to_float_image(frames)).numpy()
    assert got.shape == (10, 16) and got.dtype == np.float32
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def test_embed_frames_runs_in_eval_mode_and_restores_it() -> None:
    torch.manual_seed(0)
    encoder = nn.Sequential(nn.Flatten(), nn.Linear(12, 6), nn.Dropout(0.5))
    frames = torch.randint(0, 256, (4, 3, 2, 2), dtype=torch.uint8)
    got = embed_frames(encoder, frames)
    assert encoder.training
    encoder.eval()
    with torch.no_grad():
        np.testing.assert_allclose(got, encoder(to_float_image(frames)).numpy(), rtol=1e-6)


def test_embed_frames_errors() -> None:
    encoder = nn.Flatten()
    with pytest.raises(ValueError, match=r"frames_uint8: expected uint8 of shape \(N, C, H, W\)"):
        embed_frames(encoder, np.zeros((2, 1, 4, 4), np.float32))
    with pytest.raises(ValueError, match="frames_uint8"):
        embed_frames(encoder, np.zeros((0, 1, 4, 4), np.uint8))
    with pytest.raises(ValueError, match=r"encoder: expected \(B, D\) embeddings"):
        embed_frames(nn.Identity(), np.zeros((2, 1, 4, 4), np.uint8))


def test_pca_finds_the_stretched_direction() -> None:
    rng = np.random.default_rng(5)
    u = np.array([1.0, 2.0, -2.0, 0.0, -4.0, 0.0]) / 5.0
    x = 10.0 * rng.normal(size=(500, 1)) * u + 0.1 * rng.normal(size=(500, 6)) + 7.0
    scores, components, explained = pca(x, k=2)
    # The sign makes the largest entry positive (u's -4/5 becomes 4/5).
    np.testing.assert_allclose(components[0], -u, atol=2e-3)
    np.testing.assert_allclose(components @ components.T, np.eye(2), atol=1e-12)
    np.testing.assert_allclose(scores, (x - x.mean(axis=0)) @ components.T, atol=1e-9)
    assert explained[0] > 0.99 and explained[1] < 0.01
    assert np.var(scores[:, 0]) > np.var(scores[:, 1])


def test_pca_sign_convention() -> None:
    for seed in range(10):
        _, components, _ = pca(np.random.default_rng(seed).normal(size=(20, 5)), k=3)
        assert (components[np.arange(3), np.abs(components).argmax(axis=1)] > 0).all()


def test_pca_errors() -> None:
    with pytest.raises(ValueError, match="pca: expected"):
        pca(np.zeros((1, 3)))
    with pytest.raises(ValueError, match="pca: expected"):
        pca(np.zeros((5, 3)), k=4)
    _, _, explained = pca(np.ones((4, 3)))
    np.testing.assert_array_equal(explained, [0.0, 0.0])


def test_plot_writes_a_png(tmp_path) -> None:
    rng = np.random.default_rng(6)
    emb = rng.normal(size=(300, 8))
    path = plot_embedding_pca(emb, emb[:, 0], tmp_path / "figs" / "pca.png", title="test")
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    width, height = struct.unpack(">II", data[16:24])
    assert (width, height) == (500, 400)
    assert len(data) > 5000
    assert [p.name for p in path.parent.iterdir()] == ["pca.png"]  # no temporary left


def test_plot_errors(tmp_path) -> None:
    emb = np.zeros((5, 3))
    with pytest.raises(ValueError, match=r"pca\.jpg: expected a \.png path"):
        plot_embedding_pca(emb, np.zeros(5), tmp_path / "pca.jpg")
    with pytest.raises(ValueError, match=r"values: expected shape \(5,\)"):
        plot_embedding_pca(emb, np.zeros(4), tmp_path / "pca.png")
    assert not (tmp_path / "pca.png").exists()
