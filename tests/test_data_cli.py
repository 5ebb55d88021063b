"""navlab-data end to end: a tiny real ALE recording through the Hydra app."""

import json

from conftest import run_cli

from navlab.storage import FrameDataset


def navlab_data(tmp_path, *overrides):
    return run_cli(
        "navlab-data",
        f"paths.data_dir={tmp_path / 'data'}",
        f"hydra.run.dir={tmp_path / 'log'}",
        "data.num_envs=2",
        "data.shard_size=200",
        *overrides,
    )


def test_records_each_game_and_writes_a_run_manifest(tmp_path):
    out = navlab_data(tmp_path, "data.games=[SpaceInvaders,Phoenix]", "data.frames_per_game=500")
    assert out.returncode == 0, out.stderr[-2000:]
    for game in ("SpaceInvaders", "Phoenix"):
        ds = FrameDataset(tmp_path / "data" / "atari_play" / game)
        assert len(ds) == 500 and ds.frame_shape == (84, 84)
        assert ds.manifest["meta"]["game"] == game
    manifest = json.loads((tmp_path / "log" / "manifest.json").read_text())
    assert manifest["task"] == "data" and manifest["config"]["data"]["frames_per_game"] == 500
    assert set(manifest["outputs"]) == {"SpaceInvaders", "Phoenix"}
    # Asking again for more frames tops the datasets up instead of starting over.
    before = FrameDataset(tmp_path / "data" / "atari_play" / "Phoenix").frames(range(400))
    out = navlab_data(tmp_path, "data.games=[Phoenix]", "data.frames_per_game=700")
    assert out.returncode == 0, out.stderr[-2000:]
    ds = FrameDataset(tmp_path / "data" / "atari_play" / "Phoenix")
    assert len(ds) == 700 and (ds.frames(range(400)) == before).all()


def test_unknown_game_is_one_line(tmp_path):
    out = navlab_data(tmp_path, "data.games=[NoSuchGame]", "data.frames_per_game=10")
    assert out.returncode == 2
    errors = [ln for ln in out.stderr.splitlines() if "error:" in ln]
    assert len(errors) == 1 and "NoSuchGame" in errors[0] and "Traceback" not in out.stderr


def test_a_failing_multirun_job_does_not_stop_the_others(tmp_path):
    # job 0 fails on bad input (still_s 2 >= seconds 1), job 1 still runs; the sweep exits non-zero
    out = run_cli(
        "navlab-data",
        "-m",
        "data=campus_synthetic",
        "data.seconds=1.0,3.0",
        "data.formats=[ros1]",
        f"data.out={tmp_path}/bags_${{data.seconds}}",
        f"hydra.sweep.dir={tmp_path / 'sweep'}",
    )
    assert out.returncode == 1
    assert "need 0 <= still_s < seconds" in out.stderr
    assert not (tmp_path / "bags_1.0").exists()
    assert (tmp_path / "bags_3.0" / "session.bag").is_file()
