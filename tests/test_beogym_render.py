"""The BeoGym reference rasteriser against hand-computed pinhole, compositing and SH values."""

import numpy as np
import pytest

from navlab.envs.beogym import Gaussians, render, sh_basis

C1 = 0.4886025119029199
K = np.array([[40.0, 0.0, 16.0], [0.0, 40.0, 16.0], [0.0, 0.0, 1.0]])
W = H = 32
TINY = 1e-4  # scale so small that the 2D covariance is the 0.3 blur alone


def _scene(means, rgb, opacities, sh_rest=None):
    n = len(means)
    degree = 0 if sh_rest is None else 1
    sh = np.zeros((n, (degree + 1) ** 2, 3))
    sh[:, 0] = (np.asarray(rgb, dtype=float) - 0.5) / 0.28209479177387814
    if sh_rest is not None:
        sh[:, 1:] = sh_rest
    return Gaussians(
        means=np.asarray(means, dtype=float),
        quats=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
        scales=np.full((n, 3), TINY),
        opacities=np.asarray(opacities, dtype=float),
        sh=sh,
        sh_degree=degree,
    )


def _look_at(campos, target):
    """OpenCV world-to-camera matrix, world y pointing down in the image."""
    forward = np.asarray(target, float) - campos
    forward /= np.linalg.norm(forward)
    down = np.array([0.0, 1.0, 0.0]) - forward[1] * forward
    down /= np.linalg.norm(down)
    right = np.cross(down, forward)
    view = np.eye(4)
    view[:3, :3] = np.stack([right, down, forward])
    view[:3, 3] = -view[:3, :3] @ campos
    return view


def test_pinhole_pixel_and_blur_falloff():
    yaw = 0.4
    view = np.eye(4)
    view[:3, :3] = [[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]]
    view[:3, 3] = [0.3, -0.2, 1.0]
    # Camera point that the pinhole model puts at the centre of pixel (i=9, j=21).
    z = 3.0
    p_cam = np.array([(21.5 - 16.0) * z / 40.0, (9.5 - 16.0) * z / 40.0, z])
    p_world = view[:3, :3].T @ (p_cam - view[:3, 3])
    img = render(
        _scene([p_world], [[0.9, 0.2, 0.4]], [0.99]), view, K, W, H, background=(0.1, 0.1, 0.1)
    )
    assert img.shape == (H, W, 3) and img.dtype == np.float32
    np.testing.assert_allclose(img[9, 21], 0.99 * np.array([0.9, 0.2, 0.4]) + 0.01 * 0.1, rtol=1e-5)
    # One pixel over: alpha = o exp(-0.5 * 1 / 0.3) with the 0.3 blur as the whole covariance.
    a = 0.99 * np.exp(-0.5 / 0.3)
    np.testing.assert_allclose(img[9, 22, 0], a * 0.9 + (1 - a) * 0.1, rtol=1e-4)
    np.testing.assert_allclose(img[25, 3], [0.1, 0.1, 0.1], rtol=1e-6)


def test_front_gaussian_dominates_whatever_the_input_order():
    view = np.eye(4)
    # Both project to the centre of pixel (16, 16): camera x = y = 0.5 z / 40.
    means = [[0.5 * 2 / 40, 0.5 * 2 / 40, 2.0], [0.5 * 4 / 40, 0.5 * 4 / 40, 4.0]]
    red, blue = [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]
    bg = (0.0, 1.0, 0.0)
    front_first = render(_scene(means, [red, blue], [0.5, 0.5]), view, K, W, H, background=bg)
    back_first = render(_scene(means[::-1], [blue, red], [0.5, 0.5]), view, K, W, H, background=bg)
    np.testing.assert_array_equal(front_first, back_first)
    # C = a1 c1 + (1 - a1) a2 c2 + T bg with a1 = a2 = 0.5.
    np.testing.assert_allclose(front_first[16, 16], [0.5, 0.25, 0.25], rtol=1e-5)
    opaque = render(_scene(means, [red, blue], [0.99, 0.99]), view, K, W, H)
    assert opaque[16, 16, 0] > 50 * opaque[16, 16, 2]


def test_sh_degree_1_follows_view_direction():
    rest = np.zeros((1, 3, 3))
    rest[0, 1] = [0.4, 0.0, -0.2]  # coefficient of  C1 z
    rest[0, 2] = [0.0, 0.3, 0.5]  # coefficient of -C1 x
    g = _scene([[0.0, 0.0, 0.0]], [[0.5, 0.5, 0.5]], [0.99], sh_rest=rest)
    # The target lies exactly on the optical axis, so it covers the centre of pixel (16, 16)
    # only when cx, cy sit half a pixel off: use a K with cx = cy = 16.5.
    k = K.copy()
    k[0, 2] = k[1, 2] = 16.5
    along_z = render(g, _look_at(np.array([0.0, 0.0, -3.0]), [0, 0, 0]), k, W, H)
    along_x = render(g, _look_at(np.array([-3.0, 0.0, 0.0]), [0, 0, 0]), k, W, H)
    expect_z = np.maximum(0.5 + C1 * rest[0, 1], 0)  # d = (0, 0, 1)
    expect_x = np.maximum(0.5 - C1 * rest[0, 2], 0)  # d = (1, 0, 0)
    np.testing.assert_allclose(along_z[16, 16], 0.99 * expect_z, rtol=1e-5)
    np.testing.assert_allclose(along_x[16, 16], 0.99 * expect_x, rtol=1e-5)


def test_sh_basis_is_orthonormal_on_the_sphere():
    # Gauss-Legendre in cos(theta) x uniform phi integrates degree <= 6 polynomials exactly.
    mu, w = np.polynomial.legendre.leggauss(8)
    phi = np.arange(16) * 2 * np.pi / 16
    mu_g, phi_g = np.meshgrid(mu, phi, indexing="ij")
    s = np.sqrt(1 - mu_g**2)
    dirs = np.stack([s * np.cos(phi_g), s * np.sin(phi_g), mu_g], -1).reshape(-1, 3)
    weights = (w[:, None] * np.full(16, 2 * np.pi / 16)).reshape(-1)
    b = sh_basis(dirs, 3)
    np.testing.assert_allclose((b * weights[:, None]).T @ b, np.eye(16), atol=1e-12)


def test_background_shows_through_remaining_transmittance():
    g = _scene([[0.5 * 2 / 40, 0.5 * 2 / 40, 2.0]], [[0.8, 0.0, 0.2]], [0.5])
    img = render(g, np.eye(4), K, W, H, background=(0.2, 0.6, 1.0))
    np.testing.assert_allclose(img[16, 16], [0.5, 0.3, 0.6], rtol=1e-5)
    np.testing.assert_allclose(img[0, 0], [0.2, 0.6, 1.0], rtol=1e-6)


def test_behind_camera_is_culled_and_random_scene_is_finite():
    rng = np.random.default_rng(0)
    n = 300
    g = Gaussians(
        means=rng.uniform([-2, -2, -3], [2, 2, 6], size=(n, 3)),
        quats=rng.normal(size=(n, 4)) / 2.0,
        scales=rng.uniform(0.02, 0.3, size=(n, 3)),
        opacities=rng.uniform(0.1, 0.95, size=n),
        sh=rng.normal(scale=0.3, size=(n, 16, 3)),
        sh_degree=3,
    )
    g.quats /= np.linalg.norm(g.quats, axis=1, keepdims=True)
    img = render(g, np.eye(4), K, W, H, background=(0.3, 0.3, 0.3))
    assert np.all(np.isfinite(img)) and img.min() >= 0
    behind = _scene([[0.0, 0.0, -1.0]], [[1.0, 1.0, 1.0]], [0.99])
    np.testing.assert_array_equal(render(behind, np.eye(4), K, W, H), 0)


def test_unknown_backend_lists_known_ones():
    g = _scene([[0.0, 0.0, 2.0]], [[1.0, 1.0, 1.0]], [0.5])
    known = r"\['cpu', 'gsplat', 'reference', 'torch'\]"
    with pytest.raises(ValueError, match=rf"unknown backend 'nope'.*{known}"):
        render(g, np.eye(4), K, W, H, backend="nope")


def test_quaternion_turns_an_elongated_gaussian():
    g = _scene([[0.5 * 2 / 40, 0.5 * 2 / 40, 2.0]], [[1.0, 1.0, 1.0]], [0.9])
    g.scales[0] = [0.05, TINY, TINY]  # 1 px standard deviation along local x
    plain = render(g, np.eye(4), K, W, H)
    g.quats[0] = [np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]  # 90 degrees about z
    turned = render(g, np.eye(4), K, W, H)
    # Variance along the long axis is (40 * 0.05 / 2) ** 2 + 0.3 = 1.3 px^2.
    np.testing.assert_allclose(plain[16, 18, 0], 0.9 * np.exp(-0.5 * 4 / 1.3), rtol=1e-4)
    np.testing.assert_allclose(turned[18, 16], plain[16, 18], rtol=1e-5)
    assert turned[16, 18, 0] < 0.01 < turned[18, 16, 0]
