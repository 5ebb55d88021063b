"""BeoGym scenes: the sequence graph's neighbours and transforms, lazy sector loading with
prefetch of the focus sector's neighbours, and clear errors on a broken session."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from beogym_scenes import sector_pose, write_scene

from navlab.campus.maps import load_maps
from navlab.campus.sectors import relative_transform
from navlab.envs.beogym.gaussians import load_ply
from navlab.envs.beogym.scene import Scene


@pytest.fixture(scope="module")
def scene_root(tmp_path_factory):
    return write_scene(tmp_path_factory.mktemp("beogym") / "session", sectors=3)


@pytest.fixture
def copy_root(scene_root, tmp_path):
    """A copy of the scene to break."""
    return shutil.copytree(scene_root, tmp_path / "session")


def _edit_graph(root, edit) -> None:
    path = root / "sequence_graph.json"
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))


def test_neighbours_and_transforms_follow_the_graph(scene_root):
    scene = Scene(scene_root)
    assert scene.ids == [0, 1, 2] and scene.root == scene_root
    assert [scene.neighbours(k) for k in scene.ids] == [(1,), (0, 2), (1,)]
    for a in scene.ids:
        for b in scene.ids:
            # edges chained (0 -> 2 has none of its own) give the nodes' relative poses
            expected = relative_transform(sector_pose(a), sector_pose(b))
            assert np.allclose(scene.transform(a, b), expected, atol=1e-9)
    assert np.allclose(scene.transform(0, 2) @ scene.transform(2, 0), np.eye(4), atol=1e-12)
    assert Scene(scene_root / "sequence_graph.json").ids == [0, 1, 2]
    with pytest.raises(ValueError, match="no sector 5"):
        scene.neighbours(5)


def test_sectors_load_lazily_and_focus_prefetches_the_neighbours(scene_root):
    scene = Scene(scene_root)
    assert scene.cached() == []
    maps = scene.maps(1)
    truth = load_maps(scene_root / "sectors" / "0001")
    assert np.array_equal(maps.occupancy, truth.occupancy)
    assert np.array_equal(maps.elevation, truth.elevation, equal_nan=True)
    assert np.array_equal(
        scene.gaussians(1).means, load_ply(scene_root / "sectors/0001/splat.ply").means
    )
    assert scene.cached() == [1]
    scene.focus(0)
    assert scene.cached() == [0, 1]
    scene.focus(2)  # 0 is no longer adjacent: dropped; 2's neighbour 1 stays
    assert scene.cached() == [1, 2]
    assert scene.is_loaded(2)
    scene.gaussians(1)  # waits for a prefetch still under way
    assert scene.is_loaded(1)
    scene.close()
    assert scene.cached() == []
    lazy = Scene(scene_root, prefetch=False)
    lazy.focus(1)
    assert lazy.cached() == [1]  # neighbours load when first used, on the caller's thread


def test_a_node_without_a_splat_names_the_command_that_writes_it(copy_root):
    _edit_graph(copy_root, lambda doc: doc["nodes"][1]["files"].pop("splat"))
    with pytest.raises(ValueError) as e:
        Scene(copy_root)
    message = str(e.value)
    assert "nodes[1].files.splat: missing" in message
    assert f"navlab-data data=beogym_sectors data.session={copy_root}" in message


def test_missing_files_are_named_with_their_property(copy_root):
    (copy_root / "sectors/0002/splat.ply").unlink()
    with pytest.raises(ValueError, match=r"nodes\[2\]\.files\.splat: .*0002/splat\.ply does not"):
        Scene(copy_root)
    shutil.rmtree(copy_root / "sectors/0001")
    with pytest.raises(ValueError, match=r"nodes\[1\]\.files\.maps: .*0001/maps\.json does not"):
        Scene(copy_root)


def test_a_graph_edge_to_a_missing_sector_is_an_error(copy_root):
    _edit_graph(copy_root, lambda doc: doc["edges"][1].update({"to": 7}))
    with pytest.raises(ValueError, match=r"edges\[1\]\.to: no node with id 7"):
        Scene(copy_root)


def test_unreadable_sector_files_are_named_when_loaded(copy_root):
    (copy_root / "sectors/0001/splat.ply").write_bytes(b"not a ply")
    (copy_root / "sectors/0002/maps.npz").unlink()
    scene = Scene(copy_root)  # the files exist: found out when loaded
    scene.maps(0)
    with pytest.raises(ValueError, match=r"nodes\[1\]\.files\.splat: cannot load .*0001/splat"):
        scene.gaussians(1)
    with pytest.raises(ValueError, match=r"nodes\[2\]\.files\.maps: cannot load .*maps\.json"):
        scene.focus(2)


def test_no_graph_and_unjoined_sectors(copy_root, tmp_path):
    with pytest.raises(ValueError, match="no sequence graph"):
        Scene(tmp_path / "elsewhere")
    _edit_graph(copy_root, lambda doc: doc.update(edges=doc["edges"][:1]))  # 0 - 1, 2 alone
    scene = Scene(copy_root)
    assert scene.neighbours(2) == ()
    with pytest.raises(ValueError, match="no chain of edges joins sectors 0 and 2"):
        scene.transform(0, 2)
