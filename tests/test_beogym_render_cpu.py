"""The numba CPU rasteriser against the reference one: random scenes, culling, the scene cache."""

import numpy as np
import pytest

from navlab.envs.beogym import Gaussians, render, render_reference
from navlab.envs.beogym.render import MIN_ALPHA
from navlab.envs.beogym.render_cpu import _exp16, prepare, prepared, render_cpu, render_cpu_stats

K = np.array([[30.0, 0.0, 20.0], [0.0, 28.0, 15.0], [0.0, 0.0, 1.0]])
W, H = 40, 31  # ten spans a row group; the last row group one row outside the image


def _random_scene(seed, n, degree, depth=(-4.0, 30.0)):
    """Gaussians around the optical axis, some behind the camera and beyond the image edges,
    sizes from sub-pixel to metres, elongated in random directions."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(*depth, n)
    spread = 0.9 * np.abs(z) + 1.0  # a little wider than the view at every depth
    quats = rng.normal(size=(n, 4))
    return Gaussians(
        means=np.c_[rng.uniform(-1, 1, (n, 2)) * spread[:, None], z],
        quats=quats / np.linalg.norm(quats, axis=1, keepdims=True),
        scales=np.exp(rng.uniform(np.log(0.005), np.log(1.5), (n, 3))),
        opacities=rng.uniform(0.05, 0.99, n),
        sh=rng.normal(scale=0.4, size=(n, (degree + 1) ** 2, 3)),
        sh_degree=degree,
    )


def _view(yaw, pitch, campos):
    rot_y = [[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]]
    rot_x = [[1, 0, 0], [0, np.cos(pitch), -np.sin(pitch)], [0, np.sin(pitch), np.cos(pitch)]]
    view = np.eye(4)
    view[:3, :3] = np.asarray(rot_x) @ np.asarray(rot_y)
    view[:3, 3] = -view[:3, :3] @ np.asarray(campos, float)
    return view


def _psnr(a, b):
    return 10 * np.log10(1.0 / max(np.mean((a.astype(np.float64) - b) ** 2), 1e-30))


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("degree", [0, 3])
def test_matches_reference_on_random_scenes(seed, degree):
    g = _random_scene(seed, 400, degree)
    view = _view(0.1 * seed, -0.05, [0.2, -0.1, 0.3 * seed])
    bg = (0.2, 0.5, 0.8)
    ref = render_reference(g, view, K, W, H, background=bg)
    # Small cells: many of them, some culled, some straddling depth slabs.
    out, stats = render_cpu_stats(prepare(g, cell_size=1.5), view, K, W, H, background=bg)
    assert out.shape == (H, W, 3) and out.dtype == np.float32
    assert _psnr(out, ref) >= 40
    assert stats["total"] == len(g)
    assert stats["in_cells"] < len(g) and stats["projected"] > 50


def test_dense_wall_hides_what_is_behind_it_without_changing_the_image():
    rng = np.random.default_rng(3)
    n_wall, n_back = 3000, 500
    wall = np.c_[rng.uniform(-3, 3, (n_wall, 2)), np.full(n_wall, 2.0)]
    back = np.c_[rng.uniform(-3, 3, (n_back, 2)), rng.uniform(20, 40, n_back)]
    n = n_wall + n_back
    g = Gaussians(
        means=np.r_[wall, back],
        quats=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
        scales=np.r_[np.full((n_wall, 3), 0.2), np.full((n_back, 3), 0.3)],
        opacities=np.full(n, 0.99),
        sh=rng.normal(scale=0.4, size=(n, 1, 3)),
        sh_degree=0,
    )
    out, stats = render_cpu_stats(prepare(g, cell_size=4.0), np.eye(4), K, W, H)
    np.testing.assert_allclose(out, render_reference(g, np.eye(4), K, W, H), atol=2e-3)
    # The far cells lie behind stopped pixels: not even scanned.
    assert stats["scanned"] <= n_wall < stats["in_cells"]


def test_single_opaque_gaussian_lands_on_its_pinhole_pixel():
    view = _view(0.3, 0.1, [0.5, -0.2, 1.0])
    z = 4.0
    p_cam = np.array([(27.5 - K[0, 2]) * z / K[0, 0], (8.5 - K[1, 2]) * z / K[1, 1], z])
    p_world = view[:3, :3].T @ (p_cam - view[:3, 3])
    rgb = np.array([0.9, 0.3, 0.1])
    g = Gaussians(
        means=p_world[None],
        quats=[[1.0, 0.0, 0.0, 0.0]],
        scales=[[1e-4, 1e-4, 1e-4]],
        opacities=[0.99],
        sh=((rgb - 0.5) / 0.28209479177387814)[None, None],
        sh_degree=0,
    )
    out = render_cpu(g, view, K, W, H, background=(0.0, 0.0, 1.0))
    np.testing.assert_allclose(out[8, 27], 0.99 * rgb + [0, 0, 0.01], rtol=1e-5)
    assert np.unravel_index(np.argmax(out[..., 0]), (H, W)) == (8, 27)
    np.testing.assert_allclose(out[20, 5], [0.0, 0.0, 1.0])


def test_render_dispatches_to_the_cpu_backend():
    g = _random_scene(4, 200, 1)
    view = _view(-0.2, 0.0, [0.0, 0.0, 0.0])
    out = render(g, view, K, W, H, background=(0.1, 0.1, 0.1), backend="cpu")
    np.testing.assert_array_equal(out, render_cpu(g, view, K, W, H, background=(0.1, 0.1, 0.1)))
    assert _psnr(out, render_reference(g, view, K, W, H, background=(0.1, 0.1, 0.1))) >= 40


def test_prepared_scene_follows_the_gaussians_object_and_its_arrays():
    view = np.eye(4)
    a, b = _random_scene(5, 150, 0), _random_scene(6, 150, 0)
    assert prepared(a) is prepared(a)
    first = render_cpu(a, view, K, W, H)
    # Another object, same length: its own scene, not a's.
    assert _psnr(render_cpu(b, view, K, W, H), render_reference(b, view, K, W, H)) >= 40
    np.testing.assert_array_equal(render_cpu(a, view, K, W, H), first)
    # A replaced array is seen; an in-place edit needs prepare() again.
    a.opacities = np.full(150, 0.05, np.float32)
    assert _psnr(render_cpu(a, view, K, W, H), render_reference(a, view, K, W, H)) >= 40
    a.sh[:] = 0.0
    stale = render_cpu(a, view, K, W, H)
    prepare(a)
    assert not np.allclose(stale, render_cpu(a, view, K, W, H))
    assert _psnr(render_cpu(a, view, K, W, H), render_reference(a, view, K, W, H)) >= 40


def test_empty_scene_and_scene_behind_the_camera_give_the_background():
    empty = Gaussians(
        means=np.zeros((0, 3)),
        quats=np.zeros((0, 4)),
        scales=np.zeros((0, 3)),
        opacities=np.zeros(0),
        sh=np.zeros((0, 16, 3)),
        sh_degree=3,
    )
    bg = (0.25, 0.5, 0.75)
    out = render_cpu(empty, np.eye(4), K, W, H, background=bg)
    np.testing.assert_array_equal(out, np.broadcast_to(np.float32(bg), (H, W, 3)))
    behind = _random_scene(7, 100, 0, depth=(-10.0, -0.5))
    np.testing.assert_array_equal(render_cpu(behind, np.eye(4), K, W, H, background=bg), out)


def test_bad_camera_and_cell_size_are_rejected():
    g = _random_scene(8, 10, 0)
    with pytest.raises(ValueError, match=r"viewmat must have shape \(4, 4\)"):
        render_cpu(g, np.eye(3), K, W, H)
    with pytest.raises(ValueError, match="cell_size must be > 0"):
        prepare(g, cell_size=0.0)


def test_fast_exp_is_close_wherever_alpha_counts():
    # Powers at which even an opaque Gaussian reaches the alpha threshold; below them nothing
    # is drawn, whatever the polynomial gives.
    x = np.linspace(np.log(MIN_ALPHA), 0.0, 2001)
    approx = np.array([_exp16(np.float32(v / 16)) for v in x], dtype=np.float64)
    np.testing.assert_allclose(approx, np.exp(x), rtol=5e-4, atol=0)
    assert approx[-1] == 1.0  # an opacity-1 centre keeps alpha 0.99


@pytest.mark.parametrize("size", [(1, 1), (17, 33)])
def test_odd_image_sizes_match_the_reference(size):
    width, height = size
    g = _random_scene(9, 300, 1)
    k = np.array([[0.6 * width + 1, 0.0, width / 2], [0.0, 0.6 * width + 1, height / 2], [0, 0, 1]])
    view = _view(0.05, 0.0, [0.0, 0.0, 0.5])
    ref = render_reference(g, view, k, width, height, background=(0.3, 0.3, 0.3))
    out = render_cpu(g, view, k, width, height, background=(0.3, 0.3, 0.3))
    assert out.shape == (height, width, 3)
    assert np.abs(out - 0.3).max() > 0.05  # the scene shows, not just the background
    assert _psnr(out, ref) >= 40
