"""Eq. 4.1 projection, label voting, DBSCAN clean-up and labels.json (navlab.campus.projection)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hydra.utils import instantiate

from navlab.campus.labeller import (
    CATEGORIES,
    ColourHeightLabeller,
    Labeller,
    MaskFileLabeller,
    load_categories,
    write_mask,
)
from navlab.campus.projection import (
    LABELS_FORMAT,
    assign_labels,
    clean_labels,
    labels_path,
    project,
    read_labels_json,
    write_labels_json,
)

K = np.array([[100.0, 0.0, 50.0], [0.0, 200.0, 40.0], [0.0, 0.0, 1.0]])


def look_at(eye, target) -> np.ndarray:
    """T_world_cam of an OpenCV camera (x right, y down, z forward) at ``eye`` facing ``target``."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = eye
    return T


def test_projection_by_hand():
    pts = np.array([[0.0, 0.0, 2.0], [1.0, -0.5, 2.0], [0.0, 0.0, -1.0], [0.7, 0.1, 2.0]])
    uv, depth, visible = project(pts, K, np.eye(4), 120, 80)
    # The optical axis hits the principal point; focal lengths scale x / z and y / z.
    np.testing.assert_allclose(uv[0], [50.0, 40.0])
    np.testing.assert_allclose(uv[1], [100.0, -10.0])  # above the image
    np.testing.assert_allclose(uv[3], [85.0, 50.0])
    np.testing.assert_allclose(depth, [2.0, 2.0, -1.0, 2.0])
    assert np.isnan(uv[2]).all()  # behind the camera
    assert visible.tolist() == [True, False, False, True]
    # OpenCV pixels: pixel j spans u in [j - 0.5, j + 0.5), so u = 119.5 is past the last one.
    edges = np.array([[1.39, 0.0, 2.0], [1.385, 0.0, 2.0], [-1.01, 0.0, 2.0], [-1.012, 0.0, 2.0]])
    uv, _, visible = project(edges, K, np.eye(4), 120, 80)
    np.testing.assert_allclose(uv[:, 0], [119.5, 119.25, -0.5, -0.6])
    assert visible.tolist() == [False, True, True, False]


def test_projection_through_a_camera_pose_by_hand():
    # At (0, 0, 1) facing east: camera x is world -y (south), camera y is world -z (down).
    T = look_at([0, 0, 1], [10, 0, 1])
    uv, depth, visible = project(np.array([[5.0, 1.0, 1.0], [5.0, 0.0, 0.5]]), K, T, 120, 80)
    np.testing.assert_allclose(uv, [[30.0, 40.0], [50.0, 60.0]], atol=1e-9)
    np.testing.assert_allclose(depth, [5.0, 5.0], atol=1e-12)
    assert visible.all()
    with pytest.raises(ValueError, match="T_world_cam"):
        project(np.zeros((1, 3)), K, 2 * np.eye(4), 120, 80)


# The synthetic scene: a ground plane, a building and a bench in front of it.
VOCAB = ["pavement", "building", "bench"]
BOXES = [((6.0, -2.0, 0.0), (8.0, 2.0, 3.0), 1), ((4.0, -0.5, 0.0), (4.6, 0.5, 0.6), 2)]


def cast(origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First hit distance (inf for none) and label of rays against the ground and the boxes."""
    t = np.full(len(dirs), np.inf)
    label = np.full(len(dirs), -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = -origin[2] / dirs[:, 2]
        hit = (t_ground > 0) & (t_ground < 40)
        t[hit], label[hit] = t_ground[hit], 0
        for lo, hi, value in BOXES:
            a = (np.asarray(lo) - origin) / dirs
            b = (np.asarray(hi) - origin) / dirs
            near = np.nanmax(np.minimum(a, b), axis=1)
            far = np.nanmin(np.maximum(a, b), axis=1)
            hit = (near <= far) & (near > 0) & (near < t)
            t[hit], label[hit] = near[hit], value
    return t, label


def lidar_scan(origin) -> tuple[np.ndarray, np.ndarray]:
    az, el = np.meshgrid(np.linspace(-np.pi, np.pi, 720), np.radians(np.linspace(-30, 10, 48)))
    dirs = np.column_stack(
        [(np.cos(el) * np.cos(az)).ravel(), (np.cos(el) * np.sin(az)).ravel(), np.sin(el).ravel()]
    )
    t, label = cast(np.asarray(origin, float), dirs)
    hit = np.isfinite(t)
    return origin + dirs[hit] * t[hit, None], label[hit]


def render_mask(T_world_cam, width=160, height=120) -> tuple[np.ndarray, np.ndarray]:
    """A label mask by ray casting through pixel centres, and its K (90 degree field of view)."""
    f = width / 2
    Kc = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    jj, ii = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    rays = np.column_stack([jj.ravel(), ii.ravel(), np.ones(jj.size)]) @ np.linalg.inv(Kc).T
    dirs = rays @ T_world_cam[:3, :3].T
    _, label = cast(T_world_cam[:3, 3], dirs / np.linalg.norm(dirs, axis=1, keepdims=True))
    return label.reshape(height, width).astype(np.int32), Kc


@pytest.fixture(scope="module")
def scene():
    # The LiDAR sits above the cameras, so it sees building points that the bench hides from them.
    points, truth = lidar_scan([0.0, 0.0, 1.6])
    cams = [look_at([0.0, -0.3, 1.0], [7.0, 0.0, 1.0]), look_at([0.5, 0.5, 1.0], [6.0, -1.0, 0.5])]
    images = [(*render_mask(T), T) for T in cams]
    seen = np.zeros(len(points), bool)
    for mask, Kc, T in images:
        seen |= project(points, Kc, T, mask.shape[1], mask.shape[0])[2]
    return points, truth, images, seen


def test_two_cameras_label_two_boxes(scene):
    points, truth, images, seen = scene
    labels = assign_labels(points, images, vocabulary=VOCAB)
    assert seen.sum() > 2000 and set(truth[seen]) == {0, 1, 2}
    assert (labels[~seen] == -1).all()
    assert np.mean(labels[seen] == truth[seen]) >= 0.95
    for value in (1, 2):
        assert np.mean(labels[seen & (truth == value)] == value) >= 0.95


def test_occlusion_test_stops_hidden_points_taking_the_occluders_label(scene):
    points, truth, images, seen = scene
    plain = assign_labels(points, images, vocabulary=VOCAB)
    zbuf = assign_labels(
        points, images, vocabulary=VOCAB, occlusion_tolerance_m=0.3, occlusion_block_px=2
    )
    # Building points the bench hides from the cameras: voting blind, they become bench.
    hidden = seen & (truth == 1) & (plain == 2)
    assert hidden.sum() >= 10
    assert not (zbuf[hidden] == 2).any()
    # The test only withholds votes, so what it labels stays right (it also drops far ground
    # seen at a grazing angle, whose depths spread over a block: see the module docstring).
    labelled = zbuf >= 0
    assert np.mean(zbuf[labelled] == truth[labelled]) >= 0.98
    assert (plain[labelled] >= 0).all()


def test_votes_majority_ties_and_unlabelled_pixels():
    pts = np.array([[0.0, 0.0, 2.0], [0.3, 0.0, 2.0]])  # pixels (50, 40) and (65, 40)
    mask = np.full((80, 120), -1, np.int32)

    def with_label(a: int, b: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        m = mask.copy()
        m[40, 50], m[40, 65] = a, b
        return m, K, np.eye(4)

    images = [with_label(2, 1), with_label(2, 0), with_label(0, -1)]
    # Point 0: two votes for 2, one for 0. Point 1: one for 1, one for 0, one abstains -> tie -> 0.
    assert assign_labels(pts, images, vocabulary=VOCAB).tolist() == [2, 0]
    assert assign_labels(pts, [], vocabulary=VOCAB).tolist() == [-1, -1]
    with pytest.raises(ValueError, match=r"images\[1\]: mask values must lie in \[-1, 3\)"):
        assign_labels(pts, [with_label(0, 0), with_label(3, 0)], vocabulary=VOCAB)


def test_dbscan_keeps_the_largest_cluster_per_label():
    rng = np.random.default_rng(0)
    main = rng.uniform(0, 1, (200, 3))
    stray = rng.uniform(0, 0.5, (20, 3)) + [10.0, 0.0, 0.0]  # same label, 10 m off
    other = rng.uniform(0, 1, (50, 3)) + [0.0, 5.0, 0.0]
    lonely = np.array([[20.0, 20.0, 0.0]])  # a label on one point: DBSCAN noise
    unlabelled = rng.uniform(0, 1, (5, 3))
    # The stray points come first, so DBSCAN numbers their cluster 0.
    pts = np.concatenate([stray, main, other, lonely, unlabelled])
    labels = np.array([0] * 20 + [0] * 200 + [1] * 50 + [2] + [-1] * 5)
    out = clean_labels(pts, labels, eps_m=0.5, min_samples=5)
    assert out.dtype == np.int32
    assert (out[:20] == -1).all()
    assert (out[20:220] == 0).all()
    assert (out[220:270] == 1).all()
    assert out[270] == -1 and (out[271:] == -1).all()
    np.testing.assert_array_equal(labels[:220], [0] * 220)  # the input is not modified
    # An eps wider than the 10 m gap makes one cluster of the label: nothing is dropped.
    assert (clean_labels(pts, labels, eps_m=12.0)[:220] == 0).all()


def test_labels_json_round_trip(tmp_path):
    categories = load_categories()
    labels = np.array([1, -1, 0, 2, 2], dtype=np.int32)
    path = write_labels_json(labels_path(tmp_path, 123), labels, VOCAB, categories)
    assert path == tmp_path / "labels" / "123.json"
    doc = json.loads(path.read_text())
    assert doc == {
        "format": LABELS_FORMAT,
        "num_points": 5,
        "vocabulary": VOCAB,
        "categories": ["Ground", "Structure", "Street Furniture"],
        "labels": [1, -1, 0, 2, 2],
    }
    back, vocab, cats = read_labels_json(path)
    np.testing.assert_array_equal(back, labels)
    assert (vocab, cats) == (VOCAB, doc["categories"])
    assert sorted(p.name for p in path.parent.iterdir()) == ["123.json"]  # no temporary left


def test_labels_json_errors(tmp_path):
    with pytest.raises(ValueError, match=r"no category for vocabulary labels \['bench'\]"):
        write_labels_json(
            tmp_path / "a.json",
            np.zeros(2, int),
            VOCAB,
            {"pavement": "Ground", "building": "Structure"},
        )
    with pytest.raises(ValueError, match="values must lie"):
        write_labels_json(tmp_path / "a.json", np.array([3]), VOCAB, load_categories())
    path = tmp_path / "b.json"
    path.write_text(
        json.dumps(
            {
                "format": LABELS_FORMAT,
                "num_points": 4,
                "vocabulary": VOCAB,
                "categories": ["Ground"] * 3,
                "labels": [0, 1],
            }
        )
    )
    with pytest.raises(ValueError, match="b.json: labels: 2 but num_points 4"):
        read_labels_json(path)


def test_categories_table_loads_with_the_twelve_categories():
    categories = load_categories()
    assert set(categories.values()) == set(CATEGORIES) and len(CATEGORIES) == 12
    assert len(categories) == 277  # the table's distinct entries
    assert categories["sky"] == "Nature" and categories["drainage grate"] == "Ground"
    assert categories["security camera"] == "Architectural Elements"  # first of its two places
    assert set(ColourHeightLabeller.vocabulary) <= set(categories)


def test_categories_errors_name_file_and_label(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("Nature: [sky, tree]\nStructure: [wall, tree]\n")
    with pytest.raises(ValueError, match=r"c.yaml: label 'tree' is listed twice \(Nature and Str"):
        load_categories(path)
    path.write_text("Nature: [sky]\nFurniture: [bench]\n")
    with pytest.raises(ValueError, match="c.yaml: unknown category 'Furniture'"):
        load_categories(path)
    path.write_text("Nature: sky\n")
    with pytest.raises(ValueError, match="Nature: expected a list"):
        load_categories(path)


def test_colour_height_labeller_rules():
    rgb = {
        "blue": (90, 150, 230),
        "white": (235, 235, 240),
        "green": (40, 150, 40),
        "dark": (70, 70, 72),
        "light": (170, 170, 165),
        "red": (170, 60, 40),
    }
    image = np.zeros((4, 6, 3), np.uint8)
    for j, colour in enumerate(rgb.values()):
        image[:, j] = colour
    labeller = ColourHeightLabeller()
    assert isinstance(labeller, Labeller)
    mask = labeller.label(image, camera_id=1, stamp_ns=0)
    assert mask.dtype == np.int32 and mask.shape == (4, 6)
    names = [[ColourHeightLabeller.vocabulary[v] for v in row] for row in mask.tolist()]
    # Rows 0-1 lie above the horizon (half the height), rows 2-3 below.
    top = ["sky", "sky", "vegetation", "building", "building", "building"]
    bottom = ["building", "pavement", "grass", "road", "pavement", "building"]
    assert names == [top, top, bottom, bottom]
    with pytest.raises(ValueError, match="camera 3"):
        labeller.label(np.zeros((4, 6), np.uint8), camera_id=3, stamp_ns=5)


def test_mask_file_labeller_reads_the_masks_a_segmenter_wrote(tmp_path):
    vocabulary = [f"label{i}" for i in range(300)]  # past uint8: 16-bit PNGs
    (tmp_path / "vocabulary.json").write_text(json.dumps(vocabulary))
    mask = np.random.default_rng(0).integers(-1, 300, (5, 7)).astype(np.int32)
    write_mask(tmp_path, 2, 123, mask)
    labeller = MaskFileLabeller(tmp_path)
    assert isinstance(labeller, Labeller) and list(labeller.vocabulary) == vocabulary
    image = np.zeros((5, 7, 3), np.uint8)
    got = labeller.label(image, camera_id=2, stamp_ns=123)
    assert got.dtype == np.int32
    np.testing.assert_array_equal(got, mask)
    with pytest.raises(ValueError, match=r"cam2-124\.png: no readable mask"):
        labeller.label(image, camera_id=2, stamp_ns=124)
    with pytest.raises(ValueError, match=r"cam2-123\.png: expected a single-channel mask"):
        labeller.label(np.zeros((4, 7, 3), np.uint8), camera_id=2, stamp_ns=123)
    small = MaskFileLabeller(tmp_path, vocabulary=["a", "b"])
    with pytest.raises(ValueError, match=r"cam2-123\.png: value \d+ is past the vocabulary of 2"):
        small.label(image, camera_id=2, stamp_ns=123)
    with pytest.raises(ValueError, match=r"vocabulary\.json: cannot read"):
        MaskFileLabeller(tmp_path / "elsewhere")
    (tmp_path / "vocabulary.json").write_text('{"sky": 1}')
    with pytest.raises(ValueError, match=r"vocabulary\.json: expected a JSON list"):
        MaskFileLabeller(tmp_path)


@pytest.mark.parametrize("option", ["colour_height", "mask_files"])
def test_labeller_group_composes_and_instantiates(compose_cfg, tmp_path, option):
    cfg = compose_cfg("data", ["data=campus_labels", f"labeller={option}"])
    if option == "mask_files":
        assert cfg.labeller.root == f"{cfg.data.session}/masks"
        (tmp_path / "masks").mkdir()
        (tmp_path / "masks" / "vocabulary.json").write_text('["road"]')
        cfg.labeller.root = str(tmp_path / "masks")
    labeller = instantiate(cfg.labeller)
    assert isinstance(labeller, Labeller) and len(labeller.vocabulary) >= 1


def test_synthetic_campus_scan_labels_from_its_rendered_masks():
    from navlab.campus import synthetic
    from navlab.envs.pointnav.town import make_town

    town = make_town(0, size=(3, 3))
    K5, extrinsics, T_base_lidar = synthetic.camera_rig(5, 160, 120)
    T_world_lidar = synthetic.base_pose(30.0, 10.0, 0.3) @ T_base_lidar
    spec = synthetic.LidarSpec(beams=32, min_elevation_deg=-30.0, azimuth_step_deg=0.5)
    scan, truth = synthetic.lidar_scan(town, T_world_lidar, spec)
    points = scan[:, :3] @ T_world_lidar[:3, :3].T + T_world_lidar[:3, 3]
    images = []
    for T_lidar_cam in extrinsics.values():
        T_world_cam = T_world_lidar @ T_lidar_cam
        _, mask = synthetic.render_camera(town, K5, 160, 120, T_world_cam)
        images.append((mask, K5, T_world_cam))
    labels = assign_labels(points, images, vocabulary=synthetic.LABELS)
    assert len(points) > 10_000
    assert np.mean(labels == truth) >= 0.95
