"""The quickstart report: value probes of each pretrained encoder and PPO on a held-out game.

Reads the layout that ``navlab-quickstart`` writes under one root::

    <root>/pretrain/<encoder>/manifest.json   (navlab-pretrain: probe results)
    <root>/rl/<encoder>/metrics.csv            (navlab-rl: one row per PPO iteration)
    <root>/rl/<encoder>/manifest.json          (navlab-rl: frames, wall-clock seconds)

and writes ``report.md``, ``results.csv`` and ``reward_vs_frames.png`` beside them. Runs that
are missing or unfinished are listed in the report, not dropped.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from navlab.figures.canvas import new_figure, save_figure
from navlab.figures.metrics import episode_weighted_mean, read_metrics, smooth_rewards
from navlab.storage.atomic import atomic_write_bytes

REWARD, EPISODES = "train/episode_reward", "train/episodes"
EVAL_REWARD = "eval/episode_reward"
FIGURE, TABLE, REPORT = "reward_vs_frames.png", "results.csv", "report.md"


def _manifest(run_dir: Path) -> dict[str, Any] | None:
    path = run_dir / "manifest.json"
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err.msg} at line {err.lineno})") from None


def _final_reward(metrics: dict[str, np.ndarray], fraction: float) -> float:
    """Mean return of the episodes that ended in the last ``fraction`` of the frames."""
    frames = metrics["frames"]
    late = frames > frames[-1] * (1.0 - fraction)
    return episode_weighted_mean(metrics[REWARD][late], metrics[EPISODES][late])


def _last_eval(metrics: dict[str, np.ndarray]) -> float:
    evals = metrics.get(EVAL_REWARD)
    if evals is None or np.isnan(evals).all():
        return float("nan")
    return float(evals[~np.isnan(evals)][-1])


def collect(root: str | Path, encoders: Sequence[str], final_fraction: float = 0.2) -> dict:
    """Gathers every encoder's probe and PPO results under ``root``.

    Args:
        root: the quickstart output directory.
        encoders: the encoder names (the pretraining objectives), in report order.
        final_fraction: the share of the last frames whose episodes give the final reward.

    Returns:
        ``rows``: a dict per encoder with a finished PPO run (``encoder``, ``probe`` game ->
        R^2 or None, ``frames``, ``wall_s``, ``final_reward``, ``last_eval``); ``curves``:
        encoder -> (frames, smoothed reward, eval frames, eval rewards); ``missing``: what is
        absent, one line each; ``games``: the probed games; ``probes``: encoder -> game -> its
        probe result (``r2``, ``r2_low``, ``r2_high``, ``pretrained_on``, ...) for every
        encoder whose pretraining finished.
    """
    root = Path(root)
    rows, curves, missing, games, probes = [], {}, [], [], {}
    for name in encoders:
        pre = _manifest(root / "pretrain" / name)
        probe = {} if pre is None else pre.get("outputs", {}).get("probe", {}) or {}
        if pre is None:
            missing.append(f"pretrain/{name}: no manifest.json (the run did not finish)")
        else:
            probes[name] = probe
        games += [g for g in probe if g not in games]
        rl_dir = root / "rl" / name
        rl = _manifest(rl_dir)
        if rl is None:
            missing.append(f"rl/{name}: no manifest.json (the run did not finish)")
            continue
        metrics = read_metrics(rl_dir / "metrics.csv", required=("frames", REWARD, EPISODES))
        if len(metrics["frames"]) == 0:
            missing.append(f"rl/{name}: metrics.csv has no rows")
            continue
        outputs = rl.get("outputs", {})
        rows.append(
            {
                "encoder": name,
                "probe": {g: probe[g]["r2"] for g in probe},
                "frames": int(metrics["frames"][-1]),
                "wall_s": float(outputs.get("wall_s", metrics.get("wall_s", [math.nan])[-1])),
                "final_reward": _final_reward(metrics, final_fraction),
                "last_eval": _last_eval(metrics),
            }
        )
        window = max(1, len(metrics["frames"]) // 10)
        evals = metrics.get(EVAL_REWARD, np.full(len(metrics["frames"]), np.nan))
        has_eval = ~np.isnan(evals)
        curves[name] = (
            metrics["frames"],
            smooth_rewards(metrics[REWARD], metrics[EPISODES], window),
            metrics["frames"][has_eval],
            evals[has_eval],
        )
    return {"rows": rows, "curves": curves, "missing": missing, "games": games, "probes": probes}


def _fmt(value: float | None, digits: int) -> str:
    return "-" if value is None or math.isnan(value) else f"{value:.{digits}f}"


def _plot(curves: dict, path: Path, game: str) -> Path:
    fig = new_figure(6.0, 4.0)
    ax = fig.add_subplot()
    for name, (frames, smoothed, eval_frames, evals) in curves.items():
        (line,) = ax.plot(frames, smoothed, label=f"{name} (train)")
        if len(evals):
            ax.plot(eval_frames, evals, "o--", color=line.get_color(), label=f"{name} (eval)")
    ax.set_xlabel("agent steps (4 emulator frames each)")
    ax.set_ylabel("episode reward (raw)")
    ax.set_title(f"Frozen-encoder PPO on {game}")
    ax.grid(alpha=0.3)
    if curves:
        ax.legend()
    return save_figure(fig, path)


def _game_label(probes: dict, game: str) -> str:
    seen = any(p.get(game, {}).get("pretrained_on") for p in probes.values())
    return game if seen else f"{game} (held out)"


def _r2_text(result: dict | None) -> str:
    if not result:
        return "-"
    low, high = result.get("r2_low", math.nan), result.get("r2_high", math.nan)
    interval = "" if math.isnan(low) else f" [{low:.3f}, {high:.3f}]"
    return f"{result['r2']:.3f}{interval}"


def _probe_table(probes: dict, games: Sequence[str]) -> str:
    header = ["encoder", *(f"R^2 {_game_label(probes, g)}" for g in games)]
    lines = ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    for name, probe in probes.items():
        lines.append("| " + " | ".join([name, *(_r2_text(probe.get(g)) for g in games)]) + " |")
    return "\n".join(lines)


def noise_statement(
    probes: dict, games: Sequence[str], rows: Sequence[dict], rl_game: str
) -> list[str]:
    """Says in words which differences between encoders this one-seed run can tell apart.

    Probe: two encoders are apart on a game when their bootstrap intervals over the held-out
    episodes are disjoint (episode noise only: one pretraining seed says nothing of the seed-to-
    seed spread); otherwise the difference is within noise. PPO: one run per encoder measures no
    spread, so no difference of its rewards is a ranking.

    Returns:
        Markdown lines.
    """
    lines = [
        "Seeds: 1 per encoder. With one seed the spread between pretraining seeds and between "
        "PPO seeds is not measured, so nothing here ranks the encoders; `navlab-sweep fig3_3` "
        "runs 5 seeds and gives each thesis claim a verdict from paired differences "
        "(its claims table: outputs/sweeps/fig3_3/claims/claims.md).",
        "",
    ]
    names = list(probes)
    for game in games:
        apart, within = [], []
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                ra, rb = probes[a].get(game), probes[b].get(game)
                if not ra or not rb or math.isnan(ra.get("r2_low", math.nan)):
                    continue
                pair = f"{a} vs {b}"
                disjoint = ra["r2_low"] > rb["r2_high"] or rb["r2_low"] > ra["r2_high"]
                (apart if disjoint else within).append(pair)
        if not apart and not within:
            continue
        text = f"- Value probe on {_game_label(probes, game)}: "
        if within:
            text += f"within the noise of its held-out episodes: {', '.join(within)}"
        if apart:
            text += "; " if within else ""
            text += f"apart beyond it (disjoint intervals, one seed): {', '.join(apart)}"
        lines.append(text + ".")
    if len(rows) > 1:
        lines.append(
            f"- PPO on {rl_game}: one run per encoder, so every difference of final train or "
            "eval reward between "
            + ", ".join(r["encoder"] for r in rows)
            + " is within noise as far as this run can tell: it is one draw of each."
        )
    return lines


def write_report(
    runs: str | Path,
    *,
    encoders: Sequence[str],
    rl_game: str,
    out: str | Path | None = None,
    commands: Sequence[str] = (),
) -> Path:
    """Writes ``report.md``, ``results.csv`` and ``reward_vs_frames.png`` for one quickstart.

    Args:
        runs: the quickstart output directory (see the module docstring for its layout).
        encoders: the encoder names, in report order.
        rl_game: the game PPO trained on (for titles).
        out: where to write; defaults to ``runs``.
        commands: the commands that made the runs, listed in the report.

    Returns:
        The path of ``report.md``.
    """
    runs = Path(runs)
    out = runs if out is None else Path(out)
    found = collect(runs, encoders)
    rows, games = found["rows"], found["games"]
    _plot(found["curves"], out / FIGURE, rl_game)

    table = io.StringIO()
    header = ["encoder", *(f"probe_r2_{g}" for g in games), "frames", "wall_s"]
    header += ["final_train_reward", "last_eval_reward"]
    writer = csv.writer(table)
    writer.writerow(header)
    for r in rows:
        writer.writerow(
            [
                r["encoder"],
                *(r["probe"].get(g, "") for g in games),
                r["frames"],
                round(r["wall_s"], 1),
                "" if math.isnan(r["final_reward"]) else round(r["final_reward"], 3),
                "" if math.isnan(r["last_eval"]) else round(r["last_eval"], 3),
            ]
        )
    atomic_write_bytes(out / TABLE, table.getvalue().encode())

    probes = found["probes"]
    lines = [
        "# navlab quickstart report",
        "",
        f"Each pretrained encoder's value probe (a ridge regression from the frozen embedding to "
        "the discounted return, R^2 on held-out episodes), and frozen-encoder PPO on "
        f"**{rl_game}**, a game no encoder saw in pretraining, on top of each. Every number "
        "below was measured by this run, with one seed per encoder: read it as a smoke test of "
        'the pipeline, not as the thesis\'s result (see "What is within noise").',
        "",
        "## Value probe (no RL)",
        "",
        _probe_table(probes, games),
        "",
        "R^2 [95% bootstrap interval over the game's held-out episodes, one pretraining seed]. "
        "A pretraining game is scored on its validation episodes, never trained on; a held-out "
        "game's play data was recorded but never pretrained on (half its episodes fit the "
        "probe, half score it).",
        "",
        f"## Frozen-encoder PPO on {rl_game}",
        "",
        "| encoder | PPO frames | wall s | final train reward | last eval reward |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        cells = [r["encoder"], str(r["frames"]), _fmt(r["wall_s"], 0)]
        cells += [_fmt(r["final_reward"], 2), _fmt(r["last_eval"], 2)]
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "Final train reward: mean raw return of the training episodes that ended in the last "
        "20% of the frames. Last eval reward: the last deterministic evaluation, if any ran.",
        "",
        f"![reward vs frames]({FIGURE})",
        "",
        "## What is within noise",
        "",
        *noise_statement(probes, games, rows, rl_game),
        "",
        f"Table as CSV: [{TABLE}]({TABLE}).",
    ]
    if found["missing"]:
        lines += ["", "## Missing runs", "", *(f"- {m}" for m in found["missing"])]
    if commands:
        lines += ["", "## Commands", "", "```", *commands, "```"]
    report = out / REPORT
    atomic_write_bytes(report, ("\n".join(lines) + "\n").encode())
    return report
