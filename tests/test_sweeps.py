"""navlab-sweep: every sweep file of sweeps/ loads for each scale, and every stage's command
composes with the root config of its console script (first value of each swept parameter),
with resume=auto wherever that command takes it."""

from __future__ import annotations

import json

import pytest

from navlab.sweep import available, load_sweep, main, stage_commands

ROOTS = {
    "navlab-data": "data",
    "navlab-pretrain": "pretrain",
    "navlab-rl": "rl",
    "navlab-figure": "figure",
    "navlab-plan": "plan",
    "navlab-eval": "eval",
}


def _first_job(argv: list[str], params: dict) -> list[str]:
    """The overrides of a stage command's first job: each swept parameter at its first value."""
    first = {
        key: values[0] if isinstance(values, list) else values for key, values in params.items()
    }
    swept = [a for a in argv[1:] if a != "-m"]
    return [f"{key}={first[key]}" if (key := a.partition("=")[0]) in first else a for a in swept]


def test_there_are_sweeps():
    assert {"fig3_3"} <= set(available())


@pytest.mark.parametrize("name", available())
def test_every_stage_of_every_scale_composes(compose_cfg, name):
    base = load_sweep(name)
    for scale in base["scales"]:
        sweep = load_sweep(name, [f"scale={scale}"])
        for command in stage_commands(sweep):
            spec = sweep["stages"][command.name]
            if spec["command"] == "python":  # a benchmark: python -m benchmarks.run NAME
                from benchmarks.run import BENCHMARKS

                assert command.argv[1:3] == ["-m", "benchmarks.run"]
                names, out = command.argv[3:-2], command.argv[-2:]
                assert names and set(names) <= set(BENCHMARKS), command.argv
                assert out == ["--out", str(command.out)], command.argv  # under the sweep's out
                continue
            root = ROOTS[spec["command"]]
            overrides = _first_job(command.argv, spec.get("params") or {})
            cfg = compose_cfg(root, overrides)
            assert cfg.task_name, (name, scale, command.name)
            if "resume" in cfg:  # a re-run sweep skips its finished jobs, resumes the others
                assert cfg.resume == "auto", (name, scale, command.name)


def test_dry_run_prints_each_stage_and_bad_sweeps_are_one_line(tmp_path, capsys):
    main(["fig3_3", "--dry-run", "--stages", "pretrain,rl", "--", "hydra/launcher=joblib"])
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2 and all(line.endswith("hydra/launcher=joblib") for line in lines)
    assert " -m objective=vep,tcn,som,vip,random seed=0,1,2,3,4 " in lines[0]
    with pytest.raises(SystemExit) as exit_:
        main(["no_such_sweep"])
    assert exit_.value.code == 2
    assert "no such sweep; known:" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "figure: x\nout: o\nscale: cpu\nscales: {cpu: {}}\nstages: {a: {params: {seed: [0]}}}\n"
    )
    with pytest.raises(SystemExit):
        main([str(bad)])
    assert "stages.a: expected a mapping with a command" in capsys.readouterr().err


TINY = """
figure: tiny
out: {out}
scale: cpu
seeds: [0, 1]
methods: [d8, d16]
stages:
  pretrain:
    command: navlab-pretrain
    params: {{encoder.embedding_dim: [8, 16], seed: "${{seeds}}"}}
    subdir: d\\${{encoder.embedding_dim}}-s\\${{seed}}
    overrides: [objective=random, probe.enabled=false, data.channels=1]
  rl:
    command: navlab-rl
    params: {{tags.method: "${{methods}}", seed: "${{seeds}}"}}
    subdir: \\${{tags.method}}-s\\${{seed}}
    overrides:
      - env=catch
      - encoder.artifact=${{out}}/pretrain/\\${{tags.method}}-s\\${{seed}}/encoder.pt
      - tags.figure=tiny
      - tags.task=catch
      - resume=auto
  figure:
    command: navlab-figure
    overrides:
      - figure=curves
      - runs=${{out}}/rl
      - figure.methods: ${{methods}}
      - figure.seeds: ${{seeds}}
scales:
  cpu:
    rl: [env.num_envs=2, ppo.total_frames=128, ppo.frames_per_batch=32, ppo.minibatch_size=16,
         ppo.epochs=2, ppo.lr=0.01, ppo.eval_every=0]
"""


@pytest.mark.slow
def test_a_tiny_sweep_runs_its_stages_and_a_rerun_keeps_the_finished_runs(tmp_path, capfd):
    import csv

    out = tmp_path / "sweep"
    spec = tmp_path / "tiny.yaml"
    spec.write_text(TINY.format(out=out))
    main([str(spec)])
    with open(out / "rl" / "curves.csv", newline="") as f:
        table = {r["group"]: r for r in csv.DictReader(f)}
    assert set(table) == {"d8", "d16"}
    for method in ("d8", "d16"):
        for seed in (0, 1):
            manifest = json.loads((out / "rl" / f"{method}-s{seed}" / "manifest.json").read_text())
            assert manifest["config"]["tags"]["method"] == method
    capfd.readouterr()
    stamps = {p: p.stat().st_mtime_ns for p in (out / "rl").glob("*/metrics.csv")}
    main([str(spec), "--stages", "rl"])
    assert "finished already" in capfd.readouterr().out
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps


def test_a_stage_dir_puts_its_runs_beside_another_stages():
    commands = {c.name: c for c in stage_commands(load_sweep("fig3_3"))}
    rl = commands["rl"].out
    assert rl.name == "rl" and commands["floor"].out == commands["ceiling"].out == rl
    assert f"hydra.sweep.dir={rl}" in commands["floor"].argv
    assert "hydra.sweep.subdir=random_policy-${tags.task}-s${seed}" in commands["floor"].argv
