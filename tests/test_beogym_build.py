"""Splat sectors built from a synthetic campus session: colours from the scene's surfaces,
renders that resemble the recorded images, refinement, the graph entries and the CLI."""

import json
import shutil

import cv2
import numpy as np
import pytest
from scipy.optimize import nnls

from navlab.campus import write_synthetic_session
from navlab.campus.ingest import ingest
from navlab.campus.sectors import SEQUENCE_GRAPH, read_sequence_graph
from navlab.campus.session import build_sectors
from navlab.campus.sync import estimate_offsets
from navlab.envs.beogym import load_ply
from navlab.envs.beogym.build import (
    Refine,
    build_splat_sectors,
    refine_gaussians,
    render_intrinsics,
    sector_views,
)
from navlab.envs.beogym.render_torch import render_torch

C0 = 0.28209479177387814


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A 3 s, five-camera session cut into three sectors, each with a splat of <= 4000."""
    root = tmp_path_factory.mktemp("beogym")
    truth = write_synthetic_session(
        root / "bags", seed=1, seconds=3.0, still_s=1.0, formats=("ros1",)
    )
    session = ingest(
        [truth.bags["ros1"]],
        root / "session",
        extrinsics=truth.T_lidar_cam,
        progress=False,
        **truth.topics,
    )
    estimate_offsets(session, percentile=100.0, threshold_px=0.2)  # conf/data/campus_ingest.yaml
    build_sectors(session, images_per_sector=80)
    before = json.loads((session / SEQUENCE_GRAPH).read_text())
    made = build_splat_sectors(session, max_gaussians=4000)
    return truth, session, before, made


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    """As navlab-data runs (conf/data.yaml threads: 1)."""


def _rgb(gaussians):
    return gaussians.sh[:, 0] * C0 + 0.5


def test_every_sector_gets_a_splat_listed_in_the_graph(built):
    _, session, before, made = built
    after = json.loads((session / SEQUENCE_GRAPH).read_text())
    assert len(made) == len(after["nodes"]) == 3
    for node, old, m in zip(after["nodes"], before["nodes"], made, strict=True):
        assert node["files"] == old["files"] | {"splat": f"sectors/{node['id']:04d}/splat.ply"}
        assert {k: v for k, v in node.items() if k != "files"} == {
            k: v for k, v in old.items() if k != "files"
        }
        g = load_ply(session / node["files"]["splat"])
        assert len(g) == m.num_gaussians and 1000 < len(g) <= 4000
        assert m.coloured > 0.9 * m.num_points  # five cameras all round see most points
    assert after["edges"] == before["edges"]


def _expected_colours(truth, T_world_sector, means):
    """Base colour of the surface under each Gaussian (box face or ground class), NaN elsewhere."""
    town = truth.town()
    p = means @ T_world_sector[:3, :3].T + T_world_sector[:3, 3]
    b = town.boxes
    near = (
        (p[:, None, 0] >= b[:, 0] - 0.1)
        & (p[:, None, 0] <= b[:, 2] + 0.1)
        & (p[:, None, 1] >= b[:, 1] - 0.1)
        & (p[:, None, 1] <= b[:, 3] + 0.1)
    )
    out = np.full((len(p), 3), np.nan)
    on_box = near.any(1) & (p[:, 2] > 0.3) & (p[:, 2] < b[np.argmax(near, 1), 4] - 0.1)
    out[on_box] = town.box_rgb[np.argmax(near[on_box], 1)]
    ground = ~near.any(1) & (np.abs(p[:, 2]) < 0.1)
    out[ground] = town.weather.ground_rgb[town.ground_class(p[ground, :2])]
    return out


def _unexplained(colours, bases, fog):
    """Per colour, the distance to the nearest a * base + b * fog with a, b >= 0."""
    return np.array(
        [nnls(np.stack([b, fog], 1), c)[1] for c, b in zip(colours, bases, strict=True)]
    )


def test_gaussian_colours_follow_the_scene_surfaces(built):
    # The images show a surface's base colour scaled by light, texture and brightness and mixed
    # with fog by distance, a * base + b * fog; a colour from the wrong surface fits worse.
    truth, session, _, _ = built
    fog = truth.town().weather.fog_rgb
    errors, baselines = [], []
    rng = np.random.default_rng(0)
    for node in read_sequence_graph(session / SEQUENCE_GRAPH).nodes:
        g = load_ply(session / node.files["splat"])
        expected = _expected_colours(truth, node.T_world_sector, g.means.astype(np.float64))
        known = ~np.isnan(expected[:, 0])
        assert known.mean() > 0.5
        rgb, want = _rgb(g)[known], expected[known]
        errors.append(_unexplained(rgb, want, fog))
        baselines.append(_unexplained(rgb, want[rng.permutation(len(want))], fog))
    error, baseline = np.concatenate(errors).mean(), np.concatenate(baselines).mean()
    assert error < 0.5 * baseline, (error, baseline)


def _psnr(a, b, mask):
    return 10 * np.log10(1.0 / np.mean((a[mask] - b[mask]) ** 2))


def _corr(a, b, mask):
    return np.corrcoef(a[mask].ravel(), b[mask].ravel())[0, 1]


def test_a_render_from_a_recorded_pose_resembles_its_image(built):
    _, session, _, _ = built
    node = read_sequence_graph(session / SEQUENCE_GRAPH).nodes[1]
    g = load_ply(session / node.files["splat"])
    rng = np.random.default_rng(0)
    random = load_ply(session / node.files["splat"])
    random.sh[:, 0] = (rng.uniform(size=(len(g), 3)) - 0.5) / C0
    views = sector_views(session, node)
    for view in views[len(views) // 6 :: len(views) // 3]:
        w, h = view.width // 4, view.height // 4
        args = (view.viewmat(), render_intrinsics(view.K, 0.25, 0.25), w, h)
        image = cv2.resize(view.rgb(), (w, h), interpolation=cv2.INTER_AREA) / 255.0
        ours = render_torch(g, *args)
        # Pixels the splat covers: where a white background does not show through.
        covered = (render_torch(g, *args, background=(1.0, 1.0, 1.0)) - ours)[..., 0] < 0.2
        assert covered.mean() > 0.3
        theirs = render_torch(random, *args)
        # Structure: ours follows the image, random colours do not; and ours is closer.
        assert _corr(ours, image, covered) > max(0.4, _corr(theirs, image, covered) + 0.25)
        assert _psnr(ours, image, covered) > _psnr(theirs, image, covered) + 1.5, view.path.name


def test_refinement_lowers_the_photometric_loss(built):
    _, session, _, _ = built
    node = read_sequence_graph(session / SEQUENCE_GRAPH).nodes[0]
    g = load_ply(session / node.files["splat"])
    settings = Refine(steps=6, downscale=8, eval_images=4)
    refined, before, after = refine_gaussians(g, sector_views(session, node), settings)
    assert after < before
    assert len(refined) == len(g) and not np.allclose(refined.sh, g.sh)
    with pytest.raises(ValueError, match="refine.backend"):
        refine_gaussians(g, [], Refine(steps=1, backend="opengl"))


def test_a_session_without_a_sequence_graph_is_refused(built, tmp_path):
    _, session, _, _ = built
    shutil.copy(session / "manifest.json", tmp_path / "manifest.json")
    with pytest.raises(FileNotFoundError, match=r"sequence_graph.json.*data=campus_sectors"):
        build_splat_sectors(tmp_path)


def test_navlab_data_builds_the_splats(built, compose_cfg, tmp_path):
    from navlab.cli import DATA_BUILDERS

    _, session, _, _ = built
    copy = tmp_path / "session"
    shutil.copytree(session, copy)
    for splat in copy.glob("sectors/*/splat.ply"):
        splat.unlink()
    cfg = compose_cfg("data", ["data=beogym_sectors", f"data.session={copy}"])
    cfg.data.max_gaussians = 800
    made = DATA_BUILDERS["beogym_sectors"](cfg)
    assert made == {"sequence_graph": str(copy / SEQUENCE_GRAPH)}
    for node in read_sequence_graph(copy / SEQUENCE_GRAPH).nodes:
        assert len(load_ply(copy / node.files["splat"])) <= 800
