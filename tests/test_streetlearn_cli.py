"""navlab-data's StreetLearn paths end to end: synthetic cities, planner play data, conversion."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import run_cli

from navlab.envs.streetlearn import (
    DirectoryDataset,
    OfficialDataset,
    convert_dataset,
    generate_city,
    open_dataset,
)
from navlab.envs.streetlearn.env import StreetLearnEnv
from navlab.storage import FrameDataset

# 2 x 2 blocks of 64 x 32 panoramas: 86 panos, generated in well under a second.
TINY_CITY = (
    "data=synthetic_city",
    "data.seed=3",
    "data.generate.blocks=[2,2]",
    "data.generate.pano_size=[64,32]",
)
GOAL_DISTANCE_M = 200.0  # |goal_offset_m| = |(160, 120)|, the odometry's unit
RESPAWN_RADIUS_M = 5.0


def navlab_data(data_dir: Path, log_dir: Path, *overrides: str) -> subprocess.CompletedProcess:
    return run_cli(
        "navlab-data", f"paths.data_dir={data_dir}", f"hydra.run.dir={log_dir}", *overrides
    )


def one_line_error(out: subprocess.CompletedProcess) -> str:
    """The single ``error:`` line of a run that exited with status 2."""
    assert out.returncode == 2, out.stderr[-2000:]
    lines = [ln for ln in out.stderr.splitlines() if "error:" in ln]
    assert len(lines) == 1 and "Traceback" not in out.stderr, out.stderr[-2000:]
    return lines[0]


def assert_same_dataset(a, b) -> None:
    """Ids (in order), neighbour lists, locations and image bytes of two open datasets agree."""
    assert a.ids() == b.ids() and len(a) > 0
    for pid in a.ids():
        pa, pb = a[pid], b[pid]
        assert pa.neighbors == pb.neighbors, pid
        assert (pa.lat, pa.lng, pa.heading_deg) == (pb.lat, pb.lng, pb.heading_deg), pid
        assert pa.compressed_image == pb.compressed_image, pid


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    """A data dir holding synthetic_3 (navlab layout), written by navlab-data."""
    root = tmp_path_factory.mktemp("data")
    out = navlab_data(root, tmp_path_factory.mktemp("city_log"), *TINY_CITY)
    assert out.returncode == 0, out.stderr[-2000:]
    return root


def test_synthetic_city_is_the_generated_city_in_navlab_layout(data_dir):
    path = data_dir / "streetlearn" / "synthetic_3"
    panos, graph = generate_city(3, blocks=(2, 2), pano_size=(64, 32), progress=False)
    with open_dataset(path) as ds:
        assert isinstance(ds, DirectoryDataset)
        assert ds.ids() == tuple(p.id for p in panos)
        assert {pid: ds.neighbors(pid) for pid in ds} == {k: tuple(v) for k, v in graph.items()}
        assert [ds[p.id].compressed_image for p in panos] == [p.compressed_image for p in panos]
        assert ds.image(panos[0].id).shape == (32, 64, 3)  # pano_size is (width, height)


def test_official_format_writes_a_leveldb_that_small_cities_must_open_with_depth(
    data_dir, tmp_path
):
    out = navlab_data(tmp_path / "data", tmp_path / "log", *TINY_CITY, "data.format=official")
    assert out.returncode == 0, out.stderr[-2000:]
    path = tmp_path / "data" / "streetlearn" / "synthetic_3"
    assert (path / "CURRENT").is_file()
    manifest = json.loads((tmp_path / "log" / "manifest.json").read_text())
    assert manifest["outputs"] == {"synthetic_3": str(path)}
    with (
        open_dataset(path, min_graph_depth=0) as official,
        open_dataset(data_dir / "streetlearn" / "synthetic_3") as navlab,
    ):
        assert isinstance(official, OfficialDataset)
        assert_same_dataset(official, navlab)
        small = len(navlab)
    # The official rule drops components under 200 panos: this whole city.
    assert small < 200
    with open_dataset(path) as ds:
        assert len(ds) == 0
    with pytest.raises(ValueError, match="unless the city sets min_graph_depth"):
        StreetLearnEnv({"name": "synthetic_3", "dataset": str(path)})
    # A copy: a LevelDB opens once per process, and the env keeps the one above open.
    copy = shutil.copytree(path, tmp_path / "copy", ignore=shutil.ignore_patterns("LOCK"))
    env = StreetLearnEnv({"name": "synthetic_3", "dataset": str(copy), "min_graph_depth": 1})
    assert len(env.graph) == small


def test_existing_city_is_refused_and_left_alone(data_dir, tmp_path):
    streets = data_dir / "streetlearn"
    graph = (streets / "synthetic_3" / "graph.json").read_bytes()
    out = navlab_data(data_dir, tmp_path / "log", *TINY_CITY)
    line = one_line_error(out)
    assert str(streets / "synthetic_3") in line and "already exists" in line
    # No temporary sibling, no run manifest, the old city untouched.
    assert [p.name for p in streets.iterdir()] == ["synthetic_3"]
    assert not (tmp_path / "log" / "manifest.json").exists()
    assert (streets / "synthetic_3" / "graph.json").read_bytes() == graph


def test_resume_auto_skips_a_finished_build_rebuilds_a_deleted_one_and_refuses_new_settings(
    tmp_path,
):
    # What a re-run sweep does: the same job directory, the same settings.
    data, log = tmp_path / "data", tmp_path / "log"
    city = data / "streetlearn" / "synthetic_3"
    assert navlab_data(data, log, *TINY_CITY, "resume=auto").returncode == 0
    graph = city / "graph.json"
    stamp = graph.stat().st_mtime_ns
    again = navlab_data(data, log, *TINY_CITY, "resume=auto")
    assert again.returncode == 0 and f"finished already: {log}" in again.stdout, again.stderr
    assert graph.stat().st_mtime_ns == stamp
    shutil.rmtree(city)
    assert navlab_data(data, log, *TINY_CITY, "resume=auto").returncode == 0
    assert graph.is_file()
    line = one_line_error(navlab_data(data, log, *TINY_CITY, "resume=auto", "data.format=official"))
    assert "other settings" in line and "data.format: navlab -> official" in line, line
    assert "resume=yes: navlab-data takes null or auto" in one_line_error(
        navlab_data(data, tmp_path / "log2", *TINY_CITY, "resume=yes")
    )


def test_play_data_has_rgb_views_and_odometry(data_dir, tmp_path):
    out = navlab_data(
        data_dir,
        tmp_path / "log",
        "data=streetlearn_play",
        "data.cities=[synthetic_3]",
        "data.frames_per_city=300",
        "data.shard_size=128",
    )
    assert out.returncode == 0, out.stderr[-2000:]
    ds = FrameDataset(data_dir / "streetlearn_play" / "synthetic_3")
    assert len(ds) == 300 and tuple(ds.frame_shape) == (3, 84, 84)
    meta = ds.manifest["meta"]
    assert meta["city"] == "synthetic_3"
    assert meta["env"]["city"]["dataset"] == str(data_dir / "streetlearn" / "synthetic_3")
    odometry, action = ds.column("odometry"), ds.column("action")
    assert odometry.shape == (300, 2) and odometry.dtype == np.float32
    starts, ends = ds.episodes()
    assert len(starts) >= 2  # the planner's episodes of this city are far shorter than 300
    # An episode starts within the respawn radius of the source, the odometry's origin.
    assert (np.hypot(*odometry[starts].T) <= RESPAWN_RADIUS_M / GOAL_DISTANCE_M + 1e-6).all()
    frames = ds.frames(range(300)).astype(np.int16)
    for s, e in zip(starts, ends, strict=True):
        steps = np.arange(s, e - 1)  # row t's action leads to row t + 1's view
        moved = np.hypot(*(odometry[steps + 1] - odometry[steps]).T) * GOAL_DISTANCE_M
        turns = action[steps] != 0
        # A turn stays on the pano and changes the view; a forward move is at most one
        # street spacing (10 m, intersections jittered by 2 m).
        assert (moved[turns] == 0).all() and (moved[~turns] < 13.0).all()
        assert (np.abs(frames[steps + 1] - frames[steps])[turns].max(axis=(1, 2, 3)) > 0).all()
        assert ds.column("reward")[s:e].sum() <= 15  # L reward points at most


@pytest.mark.parametrize(
    ("city", "needles"),
    [
        ("synthetic_4", ["city 'synthetic_4'", "navlab-data data=synthetic_city"]),
        ("atlantis", ["city 'atlantis'", "known cities:", "synthetic_0", "wall_street"]),
    ],
)
def test_missing_or_unknown_city_is_one_line(city, needles, tmp_path):
    out = navlab_data(
        tmp_path / "data",
        tmp_path / "log",
        "data=streetlearn_play",
        f"data.cities=[{city}]",
        "data.frames_per_city=10",
    )
    line = one_line_error(out)
    assert all(n in line for n in needles), line
    assert not (tmp_path / "data" / "streetlearn_play").exists()


def test_convert_to_official_and_back_round_trips(data_dir, tmp_path):
    src = data_dir / "streetlearn" / "synthetic_3"
    dest = tmp_path / "official"
    out = navlab_data(
        data_dir,
        tmp_path / "log",
        "data=streetlearn_convert",
        f"data.source={src}",
        f"data.dest={dest}",
        "data.format=official",
    )
    assert out.returncode == 0, out.stderr[-2000:]
    with open_dataset(dest, min_graph_depth=0) as official, open_dataset(src) as navlab:
        assert isinstance(official, OfficialDataset)
        assert_same_dataset(official, navlab)
    # And back: the same graph.json, byte for byte.
    back = convert_dataset(dest, tmp_path / "back", format="navlab", min_graph_depth=0)
    assert (back / "graph.json").read_bytes() == (src / "graph.json").read_bytes()


def test_converting_a_small_official_city_says_why_or_keeps_its_panos(data_dir, tmp_path):
    src = data_dir / "streetlearn" / "synthetic_3"
    official = convert_dataset(src, tmp_path / "official", format="official")
    args = ("data=streetlearn_convert", f"data.source={official}")
    # 86 panos < the official loader's min_graph_depth of 200: refused, naming the knob.
    out = navlab_data(data_dir, tmp_path / "log", *args, f"data.dest={tmp_path / 'empty'}")
    assert out.returncode == 2 and "min_graph_depth" in one_line_error(out)
    assert not (tmp_path / "empty").exists()
    dest = tmp_path / "navlab"
    out = navlab_data(
        data_dir, tmp_path / "log2", *args, f"data.dest={dest}", "data.min_graph_depth=0"
    )
    assert out.returncode == 0, out.stderr[-2000:]
    with open_dataset(dest) as ds, open_dataset(src) as whole:
        assert ds.ids() == whole.ids()
