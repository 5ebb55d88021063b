"""The campus pipeline end to end on a synthetic session with ground truth: bags -> ingest ->
camera offsets -> sectors, maps and the sequence graph -> labelled scans."""

import json

import numpy as np
import pytest

from navlab.campus import write_synthetic_session
from navlab.campus.ingest import ingest
from navlab.campus.labeller import MaskFileLabeller, load_categories, write_mask
from navlab.campus.maps import OCCUPIED, load_maps
from navlab.campus.poses import camera_poses
from navlab.campus.projection import labels_path, read_labels_json
from navlab.campus.sectors import SEQUENCE_GRAPH, read_sequence_graph
from navlab.campus.session import build_sectors, label_scans, scans
from navlab.campus.sync import estimate_offsets

# conf/data/campus_ingest.yaml's sync settings
SYNC = {"percentile": 100.0, "threshold_px": 0.2}


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    root = tmp_path_factory.mktemp("campus")
    truth = write_synthetic_session(
        root / "bags", seed=1, seconds=5.0, still_s=2.0, formats=("ros1",)
    )
    out = ingest(
        [truth.bags["ros1"]],
        root / "session",
        extrinsics=truth.T_lidar_cam,
        progress=False,
        **truth.topics,
    )
    return truth, out


def test_recovered_camera_offsets_are_within_one_frame(session):
    truth, out = session
    offsets = estimate_offsets(out, **SYNC)
    assert json.loads((out / "sync.json").read_text()) == {str(k): v for k, v in offsets.items()}
    for cam, offset in truth.offsets_s.items():
        assert abs(offsets[cam] - offset) <= 1 / 15, cam
    # every image's pose, interpolated from the odometry through the extrinsics at the estimated
    # offset: within the distance the robot (1 m/s) covers in one frame
    poses = np.load(out / "poses.npz")
    for cam, stamps in truth.image_stamps_ns.items():
        T = camera_poses(
            stamps, offsets[cam], poses["t_ns"], poses["T"], truth.T_lidar_cam[cam], clamp=True
        )
        error = np.linalg.norm(T[:, :3, 3] - truth.image_T_world_cam[cam][:, :3, 3], axis=1)
        assert error.max() < 1 / 15 + 0.01, cam


def write_truth_masks(truth, root):
    """The synthetic scene's exact masks, as a perfect segmenter would write them for
    :class:`MaskFileLabeller`."""
    (root / "vocabulary.json").parent.mkdir(parents=True)
    (root / "vocabulary.json").write_text(json.dumps(list(truth.labels)))
    for cam, stamps in truth.image_stamps_ns.items():
        for index, stamp in enumerate(stamps):
            write_mask(root, cam, int(stamp), truth.render_image(cam, index)[1])


def test_sectors_maps_graph_and_labels(session):
    truth, out = session
    estimate_offsets(out, **SYNC)
    sectors = build_sectors(out, images_per_sector=120)
    graph = read_sequence_graph(out / SEQUENCE_GRAPH)
    assert len(graph.nodes) == len(sectors) >= 2 and len(graph.edges) == len(sectors) - 1
    assert sum(s.num_images for s in sectors) == sum(len(v) for v in truth.image_stamps_ns.values())
    # the occupancy of the first sector marks the synthetic obstacles (buildings, poles)
    maps = load_maps(out / sectors[0].files["maps"])
    rows, cols = np.nonzero(maps.occupancy == OCCUPIED)
    xy_sector = maps.origin_xy + (np.stack([cols, rows], 1) + 0.5) * maps.resolution_m
    T = sectors[0].T_world_sector
    xy = xy_sector @ T[:2, :2].T + T[:2, 3]
    b = truth.boxes
    inside = (
        (xy[:, None, 0] >= b[:, 0] - 0.3)
        & (xy[:, None, 0] <= b[:, 2] + 0.3)
        & (xy[:, None, 1] >= b[:, 1] - 0.3)
        & (xy[:, None, 1] <= b[:, 3] + 0.3)
    ).any(1)
    assert len(xy) > 0 and inside.mean() > 0.9
    # labels from the exact masks: >= 95% of the labelled points are right
    write_truth_masks(truth, out / "masks")
    labeller = MaskFileLabeller(out / "masks")
    n = label_scans(out, labeller, load_categories(), dbscan={"eps_m": 1.5})
    stamps, _ = scans(out)
    assert n == len(stamps) == len(truth.scan_t_ns)
    right = total = 0
    for i, t in enumerate(truth.scan_t_ns):
        labels, vocabulary, categories = read_labels_json(labels_path(out, int(t)))
        assert list(vocabulary) == list(truth.labels)
        known = labels >= 0
        right += int((labels[known] == truth.scan_labels[i][known]).sum())
        total += int(known.sum())
    assert total > 0 and right / total >= 0.95


def test_steps_refuse_an_unfinished_session(session, tmp_path):
    _, out = session
    broken = tmp_path / "s"
    broken.mkdir()
    manifest = json.loads((out / "manifest.json").read_text()) | {"complete": False}
    (broken / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="ingest did not finish"):
        build_sectors(broken)
