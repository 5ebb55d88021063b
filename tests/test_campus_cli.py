"""navlab-data's campus steps end to end on synthetic bags: bags -> session (+ sync.json) ->
sectors and the sequence graph -> labels; a bag without a configured topic is one line."""

import json

from conftest import run_cli

from navlab.campus import SyntheticTruth
from navlab.campus.sectors import read_sequence_graph


def navlab_data(tmp_path, option, *overrides):
    return run_cli(
        "navlab-data",
        f"data={option}",
        f"paths.data_dir={tmp_path}",
        f"hydra.run.dir={tmp_path / 'logs' / option}",
        *overrides,
    )


def test_campus_steps(tmp_path):
    out = navlab_data(tmp_path, "campus_synthetic", "data.seconds=5.0", "data.formats=[ros1]")
    assert out.returncode == 0, out.stderr[-2000:]
    bags = tmp_path / "campus" / "synthetic_bags"
    truth = SyntheticTruth.load(bags / "truth.npz")
    out = navlab_data(tmp_path, "campus_ingest")
    assert out.returncode == 0, out.stderr[-2000:]
    session = tmp_path / "campus" / "session"
    assert json.loads((session / "manifest.json").read_text())["complete"] is True
    offsets = json.loads((session / "sync.json").read_text())
    assert all(abs(offsets[str(c)] - o) <= 1 / 15 for c, o in truth.offsets_s.items())
    out = navlab_data(tmp_path, "campus_sectors", "data.images_per_sector=150")
    assert out.returncode == 0, out.stderr[-2000:]
    graph = read_sequence_graph(session / "sequence_graph.json")
    assert len(graph.nodes) >= 2
    out = navlab_data(tmp_path, "campus_labels")
    assert out.returncode == 0, out.stderr[-2000:]
    assert len(list((session / "labels").glob("*.json"))) == len(truth.scan_t_ns)


def test_a_missing_topic_is_one_line_naming_the_bag(tmp_path):
    out = navlab_data(tmp_path, "campus_synthetic", "data.seconds=3.0", "data.formats=[ros1]")
    assert out.returncode == 0, out.stderr[-2000:]
    out = navlab_data(tmp_path, "campus_ingest", "data.topics.lidar=/no_such_topic")
    assert out.returncode == 2
    assert "/no_such_topic" in out.stderr and "session.bag" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
