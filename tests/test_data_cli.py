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
