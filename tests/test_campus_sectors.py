"""Sectors of a session and the sequence graph file (navlab.campus.sectors)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from conftest import yaw_pose as pose

from navlab.campus.sectors import (
    GRAPH_FORMAT,
    check_pose,
    make_sectors,
    read_sequence_graph,
    relative_transform,
    sector_dir,
    sequence_edges,
    write_sequence_graph,
)

MS = 1_000_000


def session(n_frames: int, cameras: int = 5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Five cameras at 15 Hz (equal stamps across cameras), scans at 10 Hz from t = 0."""
    frames = np.arange(n_frames, dtype=np.int64) * (1000 * MS // 15)
    images = np.repeat(frames, cameras)
    scans = np.arange(0, frames[-1] + 1, 100 * MS, dtype=np.int64)
    poses = np.stack([pose(0.01 * k, 0.1 * k, 0.02 * k) for k in range(len(scans))])
    return images, scans, poses


def test_sectors_cut_every_n_images_and_own_the_scans_of_their_time():
    images, scans, poses = session(500)  # 2500 images, 334 scans over 33.3 s
    sectors = make_sectors(images, scans, poses, images_per_sector=1250)
    assert [s.num_images for s in sectors] == [1250, 1250]
    assert [s.index for s in sectors] == [0, 1]
    # Frame 250 (the 1251st image) starts sector 1 at 250 / 15 s = 16.67 s.
    assert sectors[1].image_first_ns == images[1250] == 250 * (1000 * MS // 15)
    assert sectors[0].image_last_ns == images[1249]
    # Scans at 0..16.6 s are sector 0's (167 of them, the thesis's ~167), the rest sector 1's.
    assert len(sectors[0].scan_stamps_ns) == 167
    assert sectors[1].scan_stamps_ns[0] == 16_700 * MS
    assert sum(len(s.scan_stamps_ns) for s in sectors) == len(scans)
    # The reference pose is the pose of the sector's first scan.
    np.testing.assert_array_equal(sectors[1].T_world_sector, poses[167])


def test_short_remainder_joins_last_sector_and_long_one_is_its_own():
    images, scans, poses = session(260)  # 1300 images: 50 left over < 625
    assert [s.num_images for s in make_sectors(images, scans, poses)] == [1300]
    images, scans, poses = session(400)  # 2000 images: 750 left over >= 625
    assert [s.num_images for s in make_sectors(images, scans, poses)] == [1250, 750]


def test_a_cut_never_splits_images_with_equal_stamps():
    images, scans, poses = session(30, cameras=3)  # 90 images, stamps in threes
    sectors = make_sectors(images, scans, poses, images_per_sector=10)
    # 10 images end mid-triple, so each cut moves forward to the next stamp: 12 per sector.
    assert [s.num_images for s in sectors] == [12] * 7 + [6]
    for a, b in zip(sectors[:-1], sectors[1:], strict=True):
        assert a.image_last_ns < b.image_first_ns


def test_edge_transform_is_relative_pose_by_hand():
    A = pose(0.0, 1.0, 0.0)
    B = pose(np.pi / 2, 1.0, 2.0)
    # Sector b's origin sits at (0, 2) in a's frame, turned 90 degrees: b's x axis is a's y.
    expected = pose(np.pi / 2, 0.0, 2.0)
    np.testing.assert_allclose(relative_transform(A, B), expected, atol=1e-12)
    images, scans, poses = session(500)
    sectors = make_sectors(images, scans, poses)
    (edge,) = sequence_edges(sectors)
    assert (edge.source, edge.target) == (0, 1)
    np.testing.assert_allclose(
        sectors[0].T_world_sector @ edge.T_source_target, sectors[1].T_world_sector, atol=1e-12
    )


def test_sequence_graph_round_trips(tmp_path):
    images, scans, poses = session(800)
    sectors = make_sectors(images, scans, poses)
    sectors = [
        replace(s, files={"maps": f"{sector_dir('', s.index).as_posix()}/maps.json"})
        for s in sectors
    ]
    path = write_sequence_graph(tmp_path / "sequence_graph.json", sectors)
    graph = read_sequence_graph(path)
    assert [n.index for n in graph.nodes] == [0, 1, 2]
    for got, want in zip(graph.nodes, sectors, strict=True):
        assert (got.num_images, got.image_first_ns, got.image_last_ns) == (
            want.num_images,
            want.image_first_ns,
            want.image_last_ns,
        )
        np.testing.assert_array_equal(got.scan_stamps_ns, want.scan_stamps_ns)
        np.testing.assert_array_equal(got.T_world_sector, want.T_world_sector)
        assert got.files == {"maps": f"sectors/{want.index:04d}/maps.json"}
    assert [(e.source, e.target) for e in graph.edges] == [(0, 1), (1, 2)]
    np.testing.assert_array_equal(
        graph.edges[1].T_source_target, sequence_edges(sectors)[1].T_source_target
    )
    assert graph.node(2).index == 2
    doc = json.loads(path.read_text())
    assert doc["format"] == GRAPH_FORMAT
    assert doc["nodes"][0]["scans"]["count"] == len(sectors[0].scan_stamps_ns)


@pytest.fixture
def graph_doc(tmp_path):
    images, scans, poses = session(500)
    path = write_sequence_graph(tmp_path / "g.json", make_sectors(images, scans, poses))
    return path, json.loads(path.read_text())


def _broken(path, doc, edit) -> str:
    edit(doc)
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError) as e:
        read_sequence_graph(path)
    return str(e.value)


def test_edge_to_missing_node_is_named(graph_doc):
    path, doc = graph_doc
    msg = _broken(path, doc, lambda d: d["edges"][0].update(to=7))
    assert str(path) in msg and "edges[0].to" in msg and "7" in msg


def test_non_rigid_edge_transform_is_named(graph_doc):
    path, doc = graph_doc
    scaled = (2 * np.eye(4)).tolist()
    scaled[3][3] = 1.0
    msg = _broken(path, doc, lambda d: d["edges"][0].update(transform=scaled))
    assert "edges[0].transform" in msg and "rigid" in msg


def test_reflection_and_bad_fields_are_named(graph_doc):
    path, doc = graph_doc
    mirror = np.diag([1.0, 1.0, -1.0, 1.0]).tolist()
    msg = _broken(path, doc, lambda d: d["nodes"][1].update(T_world_sector=mirror))
    assert "nodes[1].T_world_sector" in msg
    msg = _broken(path, json.loads(path.read_text()), lambda d: d["nodes"][0].pop("scans"))
    assert "nodes[0].scans: missing" in msg


def test_wrong_format_and_repeated_ids(graph_doc):
    path, doc = graph_doc
    assert "format" in _broken(path, dict(doc), lambda d: d.update(format="other/1"))
    doc["format"] = GRAPH_FORMAT
    assert "repeated id" in _broken(path, doc, lambda d: d["nodes"][1].update(id=0))


def test_bad_inputs_to_make_sectors():
    images, scans, poses = session(100)
    with pytest.raises(ValueError, match="image_stamps_ns"):
        make_sectors(images[::-1], scans, poses)
    with pytest.raises(ValueError, match="scan_poses"):
        make_sectors(images, scans, poses[:-1])
    with pytest.raises(ValueError, match=r"scan_poses\[0\]"):
        make_sectors(images, scans, poses * 2)
    # Scans only during the first half: the second sector has none.
    with pytest.raises(ValueError, match="sector 1: no scan"):
        make_sectors(images, scans[:10], poses[:10], images_per_sector=250)


def test_check_pose_accepts_rotations_and_rejects_shapes():
    T = pose(1.0, 3.0, -2.0, 0.5)
    np.testing.assert_array_equal(check_pose(T.tolist(), "T"), T)
    with pytest.raises(ValueError, match="4x4"):
        check_pose(np.stack([T, T]), "T")
