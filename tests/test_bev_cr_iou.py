"""The perception model beats the random-encoder baseline at BEV reconstruction (issue 6's
acceptance): bev_cr trains the encoder and decoder together for a few hundred steps; the
baseline trains the same decoder on a frozen, randomly initialised encoder. Both are scored on
the held-out towns' samples (bev_probe.json, written by navlab-pretrain)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
STEPS = ["trainer.max_steps=300", "trainer.max_epochs=-1", "optimizer.lr=1e-3"]


def run(command, data_dir, *overrides):
    out = subprocess.run(
        [str(BIN / command), f"paths.data_dir={data_dir}", *overrides],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert out.returncode == 0, out.stderr[-3000:]


@pytest.mark.slow
def test_bev_cr_reconstructs_heldout_bevs_better_than_a_random_encoder(tmp_path):
    data = tmp_path / "data"
    run(
        "navlab-data",
        data,
        "data=fpv_bev",
        f"hydra.run.dir={tmp_path / 'd'}",
        "data.frames_per_split=3000",
    )
    iou = {}
    for objective in ("bev_cr", "bev_decoder"):
        run_dir = tmp_path / objective
        run(
            "navlab-pretrain",
            data,
            f"objective={objective}",
            "data=fpv_bev",
            "encoder=nature_cnn",
            f"hydra.run.dir={run_dir}",
            *STEPS,
        )
        iou[objective] = json.loads((run_dir / "bev_probe.json").read_text())["reconstruction"]
    print({k: round(v["iou"], 3) for k, v in iou.items()})
    assert iou["bev_cr"]["iou"] > iou["bev_decoder"]["iou"]
