"""The differentiable torch rasteriser against the reference one, and its gradients."""

import numpy as np
import pytest
import torch

from navlab.envs.beogym import Gaussians, render, render_reference
from navlab.envs.beogym.render_torch import gaussians_to_torch, render_torch, render_torch_params

K = np.array([[40.0, 0.0, 16.0], [0.0, 40.0, 16.0], [0.0, 0.0, 1.0]])
W = H = 32
C0 = 0.28209479177387814


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    """One torch thread: two spin against each other on the 2-core test machines."""


def _random_scene(seed, n=300, degree=3, opacity=(0.1, 0.99), scale=(0.02, 0.3)):
    rng = np.random.default_rng(seed)
    quats = rng.normal(size=(n, 4))
    return Gaussians(
        means=rng.uniform([-2, -2, -3], [2, 2, 6], size=(n, 3)),
        quats=quats / np.linalg.norm(quats, axis=1, keepdims=True),
        scales=rng.uniform(*scale, size=(n, 3)),
        opacities=rng.uniform(*opacity, size=n),
        sh=rng.normal(scale=0.3, size=(n, (degree + 1) ** 2, 3)),
        sh_degree=degree,
    )


def _view(yaw, t):
    v = np.eye(4)
    v[:3, :3] = [[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]]
    v[:3, 3] = t
    return v


def _psnr(a, b):
    return 10 * np.log10(1.0 / np.mean((np.asarray(a) - np.asarray(b)) ** 2))


@pytest.mark.parametrize(
    ("seed", "degree", "chunk"),
    [(0, 3, 1 << 21), (1, 1, 1 << 21), (2, 0, 7 * W * H), (3, 2, W * H)],
)
def test_matches_the_reference_on_random_scenes(seed, degree, chunk):
    g = _random_scene(seed, degree=degree)
    view = _view(0.3 * seed, [0.2, -0.1, 0.5])
    ref = render_reference(g, view, K, W, H, background=(0.3, 0.5, 0.1))
    params = gaussians_to_torch(g)
    with torch.no_grad():
        out = render_torch_params(
            **params, sh_degree=degree, viewmat=view, K=K, width=W, height=H,
            background=(0.3, 0.5, 0.1), chunk_elements=chunk,
        )  # fmt: skip
    assert out.shape == (H, W, 3) and out.dtype == torch.float32
    assert ref.std() > 0.05  # the scene covers the view
    assert _psnr(out.numpy(), ref) >= 40


def test_opaque_stacks_stop_as_the_reference_across_chunks():
    # 40 opaque Gaussians on one ray, a quarter pixel off the centre of pixel (16, 16) so that
    # no pixel centre lies on a footprint's edge: T falls below 1e-4 within the first few.
    n = 40
    z = 2.0 + 0.1 * np.arange(n)
    means = np.stack([0.25 * z / 40, 0.25 * z / 40, z], 1)
    rgb = np.linspace(0.0, 1.0, n)[:, None] * [1.0, 0.3, 0.6]
    sh = ((rgb - 0.5) / C0)[:, None, :]

    def scene(m):
        return Gaussians(means[:m], np.tile([1.0, 0, 0, 0], (m, 1)), np.full((m, 3), 0.05),
                         np.full(m, 0.99), sh[:m], 0)  # fmt: skip

    ref = render_reference(scene(n), np.eye(4), K, W, H, background=(1.0, 1.0, 1.0))
    for chunk in (1, 2 * W * H, 1 << 21):  # one Gaussian per chunk carries the stop state
        with torch.no_grad():
            out = render_torch_params(**gaussians_to_torch(scene(n)), sh_degree=0,
                                      viewmat=np.eye(4), K=K, width=W, height=H,
                                      background=(1.0, 1.0, 1.0), chunk_elements=chunk)  # fmt: skip
        np.testing.assert_allclose(out.numpy(), ref, atol=1e-5)
    # alpha is ~0.94 at the centre: after three Gaussians T ~ 2e-4, the fourth would take it to
    # ~1e-5, so the pixel ends there with the background still showing through T ~ 2e-4;
    # without the rule the fourth would add ~1e-5 of its colour and take the background's share.
    three = render_reference(scene(3), np.eye(4), K, W, H, background=(1.0, 1.0, 1.0))
    np.testing.assert_allclose(ref[16, 16], three[16, 16], rtol=0, atol=1e-7)
    np.testing.assert_allclose(out.numpy()[16, 16], three[16, 16], rtol=0, atol=1e-6)
    assert np.abs(ref - three).max() > 1e-2  # ... while the others show around it


def test_backend_registry_renders_with_torch():
    g = _random_scene(4, n=100, degree=1)
    view = _view(0.1, [0.0, 0.0, 1.0])
    np.testing.assert_allclose(
        render(g, view, K, W, H, backend="torch"), render_torch(g, view, K, W, H), atol=0
    )
    assert _psnr(render(g, view, K, W, H, backend="torch"), render_reference(g, view, K, W, H)) > 40


def _scene_tensors(seed, n=60, dtype=torch.float64):
    g = _random_scene(seed, n=n, degree=1, opacity=(0.2, 0.8), scale=(0.05, 0.3))
    g.means[:, 2] = np.abs(g.means[:, 2]) + 1.0  # all in front of the camera
    return {k: v.to(dtype).requires_grad_() for k, v in gaussians_to_torch(g).items()}


def test_gradients_reach_every_parameter_and_match_finite_differences():
    p = _scene_tensors(5)
    target = torch.rand(H, W, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))

    def loss_of(params):
        out = render_torch_params(**params, sh_degree=1, viewmat=np.eye(4), K=K, width=W,
                                  height=H, chunk_elements=5 * W * H)  # fmt: skip
        return ((out - target) ** 2).mean()

    loss_of(p).backward()
    for name in ("means", "quats", "scales", "opacities", "sh"):
        grad = p[name].grad
        assert grad is not None and torch.isfinite(grad).all() and grad.abs().sum() > 0, name
    # central differences on a few coordinates of the means, opacities and colours
    eps = 1e-6
    for name, index in (("means", (3, 0)), ("means", (7, 2)), ("opacities", (2,)),
                        ("sh", (4, 0, 1)), ("scales", (1, 1))):  # fmt: skip
        with torch.no_grad():
            plus = {k: v.detach().clone() for k, v in p.items()}
            minus = {k: v.detach().clone() for k, v in p.items()}
            plus[name][index] += eps
            minus[name][index] -= eps
            numeric = (loss_of(plus) - loss_of(minus)) / (2 * eps)
        analytic = p[name].grad[index]
        assert abs(numeric - analytic) <= 1e-5 * max(1.0, abs(float(numeric))) + 1e-9, name


def test_a_gradient_step_on_colours_lowers_a_photometric_loss():
    p = _scene_tensors(6, dtype=torch.float32)
    g_target = _random_scene(6, n=60, degree=1, opacity=(0.2, 0.8), scale=(0.05, 0.3))
    g_target.means[:, 2] = np.abs(g_target.means[:, 2]) + 1.0
    g_target.sh[:] = np.random.default_rng(9).normal(scale=0.3, size=g_target.sh.shape)
    target = torch.as_tensor(render_reference(g_target, np.eye(4), K, W, H))

    def loss():
        out = render_torch_params(**p, sh_degree=1, viewmat=np.eye(4), K=K, width=W, height=H)
        return (out - target).abs().mean()

    before = loss()
    before.backward()
    with torch.no_grad():
        p["sh"] -= 0.5 * p["sh"].grad / p["sh"].grad.abs().max()
    after = loss()
    assert after < 0.9 * before


@pytest.mark.skipif(torch.cuda.is_available(), reason="the message is for machines without CUDA")
def test_the_gsplat_backend_names_what_it_needs():
    g = _random_scene(7, n=10, degree=0)
    with pytest.raises(ImportError, match=r"gsplat.*pip install gsplat"):
        render(g, np.eye(4), K, W, H, backend="gsplat")
