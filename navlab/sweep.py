"""``navlab-sweep NAME``: one thesis figure as a chain of navlab commands, each a Hydra multirun.

A sweep file ``sweeps/<NAME>.yaml`` names the stages (data, pretraining, RL, figure, ...) of a
figure. Each stage is a console script with its overrides; a stage with ``params`` runs as one
multirun over their product (``navlab-rl -m seed=0,1 tags.method=vep,tcn ...``), so every Hydra
launcher works (``-- hydra/launcher=joblib`` for local parallel jobs, ``hydra/launcher=
submitit_slurm`` on a cluster), and its jobs go to ``<out>/<stage>/<subdir>``, a directory named
by the job's settings (``subdir``, e.g. ``${tags.method}-s${seed}``), not by its number, so
later stages find earlier runs by name and a re-run meets its own runs: with ``resume=auto``
among a stage's overrides, finished jobs are skipped and unfinished ones resumed. A failing job
fails only itself (the multirun runs the others); a failed stage does not stop the next ones
(the figure lists what is missing), and the sweep exits non-zero at the end.

File keys: ``figure`` (its name, also the runs' ``tags.figure``), ``out`` (the sweep's
directory), ``scale`` (which entry of ``scales`` to use: ``cpu`` is sized for 2 CPU cores,
``thesis`` has the thesis's sizes), any lists the stages interpolate (``seeds``, ``methods``,
``games``, ...), ``stages`` (name -> ``command``, ``params``, ``overrides``: strings or one-key
mappings such as ``{data.cities: ${cities}}`` for list values, ``subdir``, and ``dir``: the
directory under ``out`` its runs go to, the stage's name by default, so that e.g. the floor and
ceiling runs of a figure join its ``rl`` runs) and
``scales`` (scale -> stage name -> overrides added to that stage, and ``values``: top-level keys
the scale sets, such as the thesis's cities (the command line overrides both); ``skip``: stages
it does without, such as making synthetic cities). Values are
OmegaConf; write ``\\${...}`` for what the job's own Hydra config must resolve (``\\${seed}``).

    navlab-sweep fig3_3                      # the CPU-sized default
    navlab-sweep fig3_3 scale=thesis 'seeds=[0,1,2]' -- hydra/launcher=submitit_slurm
    navlab-sweep fig3_3 --dry-run            # print the commands only
"""

from __future__ import annotations

import argparse
import re
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

SWEEPS = Path(__file__).resolve().parent.parent / "sweeps"
STAGE_KEYS = {"command", "params", "overrides", "subdir", "dir"}
VALUES = "values"  # scales.<scale>.values: top-level keys that scale sets (e.g. cities)
SKIP = "skip"  # scales.<scale>.skip: stages that scale does without


@dataclass(frozen=True)
class StageCommand:
    """One stage: its name, the command line, and where its runs go."""

    name: str
    argv: list[str]
    out: Path


def available() -> list[str]:
    """The names of the sweep files in ``sweeps/``."""
    return sorted(p.stem for p in SWEEPS.glob("*.yaml"))


def load_sweep(name: str, overrides: list[str] = ()) -> dict[str, Any]:
    """Reads ``sweeps/<name>.yaml`` (or a path), applies dotlist ``overrides`` (``scale=thesis``,
    ``seeds=[0,1,2]``) and resolves it.

    Raises:
        FileNotFoundError: no such sweep (the message lists the known ones).
        ValueError: a malformed sweep file (naming the file and key).
    """
    path = Path(name) if name.endswith(".yaml") else SWEEPS / f"{name}.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such sweep; known: {available()}")
    try:
        cfg, cli = OmegaConf.load(path), OmegaConf.from_dotlist(list(overrides))
    except (yaml.YAMLError, OmegaConfBaseException) as err:
        raise ValueError(f"{path}: {' '.join(str(err).split())}") from err
    for key in ("figure", "out", "scale", "stages", "scales"):
        if key not in cfg:
            raise ValueError(f"{path}: missing key {key!r}")
    scale = cli.get("scale", cfg.scale)
    if scale not in cfg.scales:
        raise ValueError(f"{path}: scale {scale!r} is none of scales {list(cfg.scales)}")
    # the file, then the scale's own values (e.g. the thesis's cities), then the command line
    cfg = OmegaConf.merge(cfg, (cfg.scales[scale] or {}).get(VALUES) or {}, cli)
    for stage, spec in cfg.stages.items():
        if not isinstance(spec, DictConfig) or "command" not in spec:
            raise ValueError(f"{path}: stages.{stage}: expected a mapping with a command")
        unknown = set(spec) - STAGE_KEYS
        if unknown:
            raise ValueError(f"{path}: stages.{stage}: unknown keys {sorted(unknown)}")
        if spec.get("params") and "subdir" not in spec:
            raise ValueError(f"{path}: stages.{stage}: a stage with params needs a subdir")
    for scale, stages in cfg.scales.items():
        unknown = set(stages or {}) - set(cfg.stages) - {VALUES, SKIP}
        unknown |= set((stages or {}).get(SKIP) or []) - set(cfg.stages)
        if unknown:
            raise ValueError(f"{path}: scales.{scale}: no stages {sorted(unknown)}")
    try:
        resolved = OmegaConf.to_container(cfg, resolve=True)
    except OmegaConfBaseException as err:
        raise ValueError(f"{path}: {type(err).__name__}: {err}".splitlines()[0]) from err
    resolved["path"] = str(path)
    return resolved


def _values(values: Any) -> str:
    """A Hydra sweep value list: ``a,b,c``."""
    if isinstance(values, list | ListConfig):
        return ",".join(str(v) for v in values)
    return str(values)


def _hydra_value(value: Any) -> str:
    """A value in Hydra's override grammar: lists ``[a,b]``, mappings ``{key:value}``, and a
    string quoted (``"..."``, with ``\\`` and ``"`` escaped) unless it is a plain word."""
    if isinstance(value, list):
        return "[" + ",".join(_hydra_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ",".join(f"{k}:{_hydra_value(v)}" for k, v in value.items()) + "}"
    if isinstance(value, str) and not re.fullmatch(r"[\w./-]+", value):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return str(value)


def _override(item: Any) -> str:
    """An override of a stage: a string as it is, or a one-key mapping ``{key: value}`` with a
    list or mapping value written as Hydra reads one (``key=[a,b]``, ``key=[{a:1}]``)."""
    if not isinstance(item, dict):
        return str(item)
    ((key, value),) = item.items()
    return f"{key}={_hydra_value(value)}"


def stage_commands(sweep: dict[str, Any], extra: list[str] = ()) -> list[StageCommand]:
    """The command of every stage, in the file's order, with ``extra`` arguments appended to
    each navlab command (launcher settings). A command of another program (``python``, for a
    benchmark) runs in the bin directory of this interpreter with its overrides as arguments,
    without Hydra's.
    """
    out, bin_dir = Path(sweep["out"]), Path(sys.executable).parent
    scale = sweep["scales"][sweep["scale"]] or {}
    commands = []
    for name, spec in sweep["stages"].items():
        if name in (scale.get(SKIP) or []):
            continue
        params = spec.get("params") or {}
        argv = [str(bin_dir / spec["command"])]
        if params:
            argv.append("-m")
            argv += [f"{key}={_values(values)}" for key, values in params.items()]
        argv += [_override(o) for o in spec.get("overrides") or []]
        argv += [_override(o) for o in scale.get(name) or []]
        where = out / spec.get("dir", name)
        if not spec["command"].startswith("navlab-"):  # e.g. python -m benchmarks.run NAME
            commands.append(StageCommand(name, argv, where))
            continue
        if params:
            argv += [f"hydra.sweep.dir={where}", f"hydra.sweep.subdir={spec['subdir']}"]
        else:
            argv.append(f"hydra.run.dir={where}")
        commands.append(StageCommand(name, [*argv, *extra], where))
    return commands


def run(commands: list[StageCommand]) -> list[str]:
    """Runs every stage in order; returns the names of those that failed."""
    failed = []
    for number, stage in enumerate(commands, start=1):
        head = f"[{number}/{len(commands)}] {stage.name}"
        print(f"{head}\n  $ {shlex.join(stage.argv)}", flush=True)
        began = time.perf_counter()
        code = subprocess.run(stage.argv).returncode
        took = time.perf_counter() - began
        if code != 0:
            failed.append(stage.name)
            print(f"{head}: exit status {code} after {took:.0f} s; going on", flush=True)
        else:
            print(f"{head}: finished in {took:.0f} s", flush=True)
    return failed


def main(argv: list[str] | None = None) -> None:
    """``navlab-sweep NAME [key=value ...] [--dry-run] [-- stage arguments ...]``."""
    argv = sys.argv[1:] if argv is None else argv
    extra: list[str] = []
    if "--" in argv:
        at = argv.index("--")
        argv, extra = argv[:at], argv[at + 1 :]
    parser = argparse.ArgumentParser(
        prog="navlab-sweep", description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("name", help=f"a sweep of sweeps/ ({', '.join(available())}) or a path")
    parser.add_argument("overrides", nargs="*", help="key=value settings of the sweep file")
    parser.add_argument("--dry-run", action="store_true", help="print the commands only")
    parser.add_argument("--stages", help="comma-separated stages to run (default: all)")
    args = parser.parse_args(argv)
    try:
        sweep = load_sweep(args.name, args.overrides)
        commands = stage_commands(sweep, extra)
        if args.stages:
            wanted = args.stages.split(",")
            unknown = sorted(set(wanted) - {c.name for c in commands})
            if unknown:
                raise ValueError(f"--stages: {sweep['path']} has no stages {unknown}")
            commands = [c for c in commands if c.name in wanted]
    except (FileNotFoundError, ValueError) as err:
        print(f"navlab-sweep: error: {err}", file=sys.stderr)
        sys.exit(2)
    if args.dry_run:
        for c in commands:
            print(shlex.join(c.argv))
        return
    failed = run(commands)
    if failed:
        print(f"navlab-sweep: stages {failed} failed; re-run to resume", file=sys.stderr)
        sys.exit(1)
    print(f"navlab-sweep: {sweep['figure']} done under {sweep['out']}")
