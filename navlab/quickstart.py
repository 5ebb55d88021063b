"""``navlab-quickstart`` (``make demo``): the whole VEP pipeline, small, as navlab CLI commands.

Stages: record play data of the pretraining games and of the held-out game (``navlab-data``),
pretrain one encoder per objective on the pretraining games and probe it on all of them
(``navlab-pretrain``), train frozen-encoder PPO on the held-out game on each (``navlab-rl``),
and write the report (``navlab-figure figure=quickstart``). Every stage is a
command a user could type; each is printed before it runs. A stage whose run directory already
holds a finished run made by the same command is skipped, an unfinished one is resumed, and one
made by another command is an error (so a re-run never mixes settings).
"""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig


@dataclass(frozen=True)
class Stage:
    """One CLI command and the run directory it writes (None: always run; it resumes itself)."""

    name: str
    command: list[str]
    run_dir: Path | None = None
    checkpoint: str = ""  # relative to run_dir: its presence means "resume"


def _listing(items) -> str:
    return "[" + ",".join(str(i) for i in items) + "]"


def plan(cfg: DictConfig) -> list[Stage]:
    """The stages of a quickstart config, in order."""
    out, bin_dir = Path(cfg.out), Path(sys.executable).parent
    data_dir = out / "data"
    games, seed = f"data.games={_listing(cfg.games)}", f"seed={cfg.seed}"
    # The held-out game's play data too: the value probe scores it, pretraining never reads it.
    probed = _listing([*cfg.games, *([cfg.rl_game] if cfg.rl_game not in cfg.games else [])])

    def command(program: str, log_dir: Path, *args: str) -> list[str]:
        return [str(bin_dir / program), *args, f"hydra.run.dir={log_dir}"]

    stages = [
        Stage(
            "record play data",
            command(
                "navlab-data",
                data_dir / "log",
                f"paths.data_dir={data_dir}",
                f"data.games={probed}",
                f"data.frames_per_game={cfg.frames_per_game}",
                seed,
                *cfg.data,
            ),
        )
    ]
    for name in cfg.encoders:
        run = out / "pretrain" / name
        args = (f"objective={name}", f"paths.data_dir={data_dir}", games, f"probe.games={probed}")
        args = (*args, seed, *cfg.pretrain)
        stages.append(
            Stage(
                f"pretrain {name}",
                command("navlab-pretrain", run, *args),
                run,
                "checkpoints/last.ckpt",
            )
        )
    for name in cfg.encoders:
        run = out / "rl" / name
        artifact = out / "pretrain" / name / "encoder.pt"
        args = (f"env.game={cfg.rl_game}", f"encoder.artifact={artifact}", seed, *cfg.rl)
        stages.append(
            Stage(
                f"PPO on {cfg.rl_game} with the {name} encoder",
                command("navlab-rl", run, *args),
                run,
                "checkpoints/last.pt",
            )
        )
    report = (
        "figure=quickstart",
        f"runs={out}",
        f"figure.encoders={_listing(cfg.encoders)}",
        f"figure.rl_game={cfg.rl_game}",
    )
    stages.append(Stage("report", command("navlab-figure", out / "report_log", *report)))
    return stages


def _arguments(command: list[str]) -> list[str]:
    """A command's arguments without the program path and without ``resume=``."""
    return [a for a in command[1:] if not a.startswith("resume=")]


def prepare(stage: Stage) -> list[str] | None:
    """The command to run for ``stage``, or None when its finished run can be kept.

    Raises:
        FileExistsError: the run directory holds a run made by another command.
    """
    if stage.run_dir is None:
        return stage.command
    manifest = stage.run_dir / "manifest.json"
    if manifest.is_file():
        made_by = json.loads(manifest.read_text()).get("command", [])
        if _arguments(made_by) == _arguments(stage.command):
            return None
        raise FileExistsError(
            f"{stage.run_dir} holds a run made by `{shlex.join(made_by[1:])}`, not by this "
            f"quickstart's `{shlex.join(stage.command[1:])}`: remove it or choose another out="
        )
    if (stage.run_dir / stage.checkpoint).is_file():
        return [*stage.command, f"resume={stage.run_dir}"]
    return stage.command


def run_stages(cfg: DictConfig) -> Path:
    """Runs every stage in order; stops at the first that fails (a re-run resumes from there).

    Returns:
        The report's path.
    """
    stages = plan(cfg)
    start = time.perf_counter()
    for number, stage in enumerate(stages, start=1):
        command = prepare(stage)
        head = f"[{number}/{len(stages)}] {stage.name}"
        if command is None:
            print(f"{head}: done before, kept ({stage.run_dir})", flush=True)
            continue
        print(f"{head}\n  $ {shlex.join(command)}", flush=True)
        began = time.perf_counter()
        code = subprocess.run(command).returncode
        if code != 0:
            print(
                f"navlab-quickstart: error: stage '{stage.name}' failed with exit status {code}; "
                "fix the cause and re-run to continue from there",
                file=sys.stderr,
            )
            sys.exit(code)
        print(f"{head}: finished in {time.perf_counter() - began:.0f} s", flush=True)
    print(f"\nquickstart finished in {time.perf_counter() - start:.0f} s", flush=True)
    return Path(cfg.out) / "report.md"
