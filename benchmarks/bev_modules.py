"""Per-module inference runtime of the BEV navigation system (thesis ch. 2, Fig. 2.7), on CPU.

Each module of the two deployment paths runs with the thesis's sizes and random weights
(timing does not depend on the weights):

- perception: ``ResNetEncoder`` depth 50 on one (3, 84, 84) float FPV to D, the embedding
  size (D = 32, the upstream latent the MDN-LSTM reads, and D = 512, conf/encoder/resnet50.yaml);
  the Nature-CNN on the same input for reference;
- ``BEVDecoder``: D -> 64 x 64 BEV logits;
- memory: one ``MDNRNN.predict`` step (latent D, action 2, hidden 256, 5 Gaussians) with its
  LSTM state carried from the previous call;
- ASC: ``AnchorStateCheck`` over 1439 anchors, l2 and cosine;
- TSC: ``TemporalStateCheck.step`` (one LSTM step and the confidence check), no anchor snap;
- policy: the actor of ``navlab.rl.networks.make_heads`` (one linear layer, tanh-Gaussian over
  the bounded (throttle, steer) action, deterministic action) over [embedding, goal(3)],
  TensorDict wrapping included. ``make_heads`` reads only the specs of its env, so a stand-in
  holding the PointNav env's action and embedding specs builds exactly the trained heads;
- planner: ``plan_velocity`` (inflation, connectivity, A*, carrot) on 64 x 64 BEVs rendered
  at random road and sidewalk poses of ``make_town(0)``, to goals 2-12 m away in any direction;
- the RL path, encoder + ASC (l2) + TSC (predictions snapped to anchors, as
  ``make_robustness("asc_tsc")`` builds it) + policy, and the planning path, encoder + decoder
  + thresholding + planner. The planner reads the rendered BEV of the same pose, not the
  reconstruction: a random decoder's map is no road layout, and A*'s cost depends on the map.
  TorchRL's transform machinery around the checks is not timed.

Batch 1 (one robot, real time) gives the median and 90th percentile milliseconds per call,
with one torch (and OpenCV) thread and with all cores; batch 32 gives frames per second with
all cores (the planner, per robot, plans the 32 one after another). Calls run under
``torch.inference_mode`` after warm-up calls, for about ``SECONDS`` each. The cores may be
shared with other work, and a multi-threaded torch call slows down many times over when one
of its threads loses its core (measured here: ResNet-50 at batch 1 with 2 threads went from
26 ms to 1.7 s while another process kept one of the 2 cores busy), so the JSON records the
mean number of cores other processes used during the run, and a warning is printed when that
exceeds ``BUSY_CORES``.

Fig. 2.7's numbers come from other hardware (the robot ran the ResNet-50 on a Coral EdgeTPU,
thesis section 2.4; the figure does not say where the rest ran); these CPU numbers are not
comparable with them, only with each other.
"""

from __future__ import annotations

import itertools
import math
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import cv2
import numpy as np
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.utils import ExplorationType, set_exploration_type

from benchmarks.pointnav import BEV, FPV, free_poses
from navlab.encoders import MDNRNN, BEVDecoder, NatureCNN, ResNetEncoder, to_float_image
from navlab.envs.pointnav.navigate import PlannerSettings, plan_velocity
from navlab.envs.pointnav.render import render_bev, render_fpv
from navlab.envs.pointnav.robot import DiffDrive
from navlab.envs.pointnav.town import make_town
from navlab.rl.networks import make_heads
from navlab.rl.robustness import AnchorStateCheck, TemporalStateCheck

DIMS = (32, 512)
NUM_ANCHORS = 1439  # thesis: anchor embeddings of the labelled validation frames
GOAL_DIM = 3  # the PointNav env's goal observation (dx / D, dy / D, heading error / pi)
ACTION_DIM = 2
TOWN_SEED = 0
SCENES = 128
SCENE_SEED = 0
GOAL_RANGE_M = (2.0, 12.0)  # up to PlannerSettings.horizon_m, the farthest local goal
THROUGHPUT_BATCH = 32
SECONDS = 0.6  # per measurement; three per module
WARMUP = 3
MIN_CALLS = 3
BUSY_CORES = 0.2  # other processes' mean core use above which the figures are suspect
NOTE = (
    "Fig. 2.7 timed the modules on other hardware (the robot's Coral EdgeTPU ran the ResNet-50); "
    "these CPU figures are not comparable with it, only with each other"
)

Call = Callable[[], object]


@dataclass(frozen=True)
class Scenes:
    """Inputs at random free poses of one town.

    Attributes:
        fpv: (N, 3, 84, 84) float FPVs in [0, 1].
        bev: (N, 64, 64) bool occupancy, robot at the centre facing up.
        goal_m: (N, 2) robot-frame ``(dx forward, dy left)`` planner goals in metres.
        goal_obs: (N, 3) goal observations in [-1, 1], the policy's extra input.
    """

    fpv: torch.Tensor
    bev: np.ndarray
    goal_m: np.ndarray
    goal_obs: torch.Tensor


def make_scenes(n: int = SCENES, seed: int = SCENE_SEED) -> Scenes:
    """FPVs, BEVs and goals at ``n`` seeded road and sidewalk poses of ``make_town(TOWN_SEED)``.

    Args:
        n: how many poses.
        seed: seeds the poses and goals.

    Returns:
        The scenes.
    """
    rng = np.random.default_rng(seed)
    town = make_town(TOWN_SEED)
    poses = [tuple(map(float, p)) for p in free_poses(town, n, rng)]
    fpv = np.stack([render_fpv(town, p, **FPV) for p in poses]).transpose(0, 3, 1, 2)
    bev = np.stack([render_bev(town, p, **BEV) for p in poses]) > 0
    distance = rng.uniform(*GOAL_RANGE_M, n)
    bearing = rng.uniform(-math.pi, math.pi, n)
    goal_m = np.stack([distance * np.cos(bearing), distance * np.sin(bearing)], axis=1)
    return Scenes(
        fpv=to_float_image(torch.from_numpy(np.ascontiguousarray(fpv))),
        bev=bev,
        goal_m=goal_m,
        goal_obs=torch.from_numpy(rng.uniform(-1.0, 1.0, (n, GOAL_DIM)).astype(np.float32)),
    )


def batch_indices(n: int, batch: int) -> list[np.ndarray]:
    """The scene indices of consecutive batches that cover ``n`` scenes once (wrapping round).

    Args:
        n: scenes, >= 1.
        batch: scenes per batch, >= 1.

    Returns:
        ``ceil(n / batch)`` (batch,) index arrays.
    """
    if n < 1 or batch < 1:
        raise ValueError(f"batch_indices: n and batch must be >= 1, got {n} and {batch}")
    return [np.arange(i, i + batch) % n for i in range(0, n, batch)]


def latency(
    call: Call, *, seconds: float = SECONDS, warmup: int = WARMUP, min_calls: int = MIN_CALLS
) -> dict[str, float]:
    """Milliseconds per call of ``call``: warm-up calls, then timed calls.

    Args:
        call: the workload, one call per measurement.
        seconds: keep timing calls until this much time has passed...
        warmup: untimed calls first.
        min_calls: ...and at least this many calls were timed.

    Returns:
        ``{"median_ms", "p90_ms", "calls"}``.
    """
    for _ in range(warmup):
        call()
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < min_calls or time.perf_counter() - start < seconds:
        t = time.perf_counter()
        call()
        times.append(time.perf_counter() - t)
    ms = 1e3 * np.asarray(times)
    return {
        "median_ms": float(np.median(ms)),
        "p90_ms": float(np.percentile(ms, 90)),
        "calls": len(ms),
    }


@contextmanager
def threads(n: int) -> Iterator[None]:
    """``n`` torch intra-op and OpenCV threads, restored afterwards."""
    before = torch.get_num_threads(), cv2.getNumThreads()
    torch.set_num_threads(n)
    cv2.setNumThreads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before[0])
        cv2.setNumThreads(before[1])


def cpu_seconds() -> tuple[float, float] | None:
    """(CPU seconds of all processes, of this one) so far; None without Linux's /proc/stat."""
    try:
        with open("/proc/stat") as f:
            fields = [int(x) for x in f.readline().split()[1:]]
    except OSError:
        return None
    busy = sum(fields[:3]) + sum(fields[5:8])  # user nice system, irq softirq steal
    own = os.times()
    return busy / os.sysconf("SC_CLK_TCK"), own.user + own.system


class OtherLoad:
    """The mean number of cores other processes use from construction to :meth:`cores`."""

    def __init__(self) -> None:
        self._cpu, self._start = cpu_seconds(), time.perf_counter()

    def cores(self) -> float | None:
        """Other processes' CPU seconds per wall second so far; None without /proc/stat."""
        cpu, wall_s = cpu_seconds(), time.perf_counter() - self._start
        if self._cpu is None or cpu is None or wall_s <= 0:
            return None
        others = (cpu[0] - self._cpu[0]) - (cpu[1] - self._cpu[1])
        return max(others, 0.0) / wall_s


def policy_actor(dim: int) -> nn.Module:
    """The deployed actor of ``make_heads`` (no hidden layer) over ``dim + 3`` features.

    ``make_heads`` reads only its env's specs, so a stand-in with the PointNav env's bounded
    (throttle, steer) action and the ``embedding`` observation (embedding, then goal) of one
    unbatched env builds the heads the RL run trains.
    """
    specs = SimpleNamespace(
        batch_size=torch.Size([]),
        full_action_spec=Composite(action=Bounded(-1.0, 1.0, shape=(ACTION_DIM,))),
        observation_spec=Composite(embedding=Unbounded(shape=(dim + GOAL_DIM,))),
    )
    actor, _ = make_heads(specs)  # type: ignore[arg-type]
    return actor.eval()


@dataclass
class System:
    """The modules of the navigation system at embedding size ``dim`` (random weights)."""

    dim: int
    encoder: nn.Module
    decoder: BEVDecoder
    memory: MDNRNN
    asc: dict[str, AnchorStateCheck]
    actor: nn.Module

    @classmethod
    def build(cls, dim: int, num_anchors: int = NUM_ANCHORS) -> System:
        """Builds every module; ``num_anchors`` random anchors for each ASC metric."""
        anchors = torch.randn(num_anchors, dim)
        return cls(
            dim=dim,
            encoder=ResNetEncoder(depth=50, embedding_dim=dim).eval(),
            decoder=BEVDecoder(embedding_dim=dim, bev_size=BEV["size"]).eval(),
            memory=MDNRNN(latent_dim=dim, action_dim=ACTION_DIM).eval(),
            asc={m: AnchorStateCheck.from_anchors(anchors, metric=m) for m in ("l2", "cosine")},
            actor=policy_actor(dim),
        )

    def tsc(self, *, snap: bool) -> TemporalStateCheck:
        """A fresh TSC (its stream state starts empty), predictions snapped to the l2 anchors
        when ``snap``."""
        return TemporalStateCheck(self.memory, snap=self.asc["l2"] if snap else None)


def _cycle(items: list[Any]) -> Callable[[], Any]:
    return itertools.cycle(items).__next__


def _plan(scenes: Scenes, index: np.ndarray) -> None:
    settings, robot = PlannerSettings(bev_size=BEV["size"], bev_metres=BEV["metres"]), DiffDrive()
    for i in index:
        plan_velocity(scenes.bev[i], tuple(scenes.goal_m[i]), settings, robot)


def encoder_call(encoder: nn.Module, scenes: Scenes, batch: int) -> Call:
    """One forward of ``encoder`` on the next ``batch`` FPVs."""
    frames = _cycle([scenes.fpv[i] for i in batch_indices(len(scenes.fpv), batch)])
    return lambda: encoder(frames())


def planner_call(scenes: Scenes, batch: int) -> Call:
    """``plan_velocity`` for each of the next ``batch`` scenes, one after another."""
    index = _cycle(batch_indices(len(scenes.bev), batch))
    return lambda: _plan(scenes, index())


def system_calls(system: System, scenes: Scenes, batch: int) -> dict[str, Call]:
    """The timed call of every module and path of ``system`` at ``batch``, keyed by row name.

    Each call takes the next batch of scenes; stateful modules (the LSTM, TSC) carry their
    state from call to call, one stream per batch row.
    """
    d, n = system.dim, len(scenes.fpv)
    index = batch_indices(n, batch)
    rng = torch.Generator().manual_seed(0)
    latents = _cycle([torch.randn(batch, d, generator=rng) for _ in index])
    actions = _cycle([torch.rand(batch, ACTION_DIM, generator=rng) * 2 - 1 for _ in index])
    goals = _cycle([scenes.goal_obs[i] for i in index])
    frames = _cycle([(scenes.fpv[i], scenes.goal_obs[i]) for i in index])
    state = None

    def lstm() -> torch.Tensor:
        nonlocal state
        z_next, state = system.memory.predict(latents(), actions(), state)
        return z_next

    def act(z: torch.Tensor, goal: torch.Tensor) -> TensorDict:
        obs = TensorDict({"embedding": torch.cat([z, goal], dim=1)}, batch_size=[len(z)])
        return system.actor(obs)

    tsc, rl_tsc = system.tsc(snap=False), system.tsc(snap=True)

    def rl_path() -> TensorDict:
        fpv, goal = frames()
        z = system.asc["l2"](system.encoder(fpv))[0]
        return act(rl_tsc.step(z, actions())[0], goal)

    planning = _cycle(index)

    def planning_path() -> np.ndarray:
        i = planning()
        logits = system.decoder(system.encoder(scenes.fpv[i]))
        reconstruction = (logits[:, 0] > 0).numpy()  # what a trained decoder gives the planner
        _plan(scenes, i)
        return reconstruction

    return {
        f"ResNet-50 encoder (D={d})": encoder_call(system.encoder, scenes, batch),
        f"BEV decoder 64x64 (D={d})": lambda: system.decoder(latents()),
        f"MDN-LSTM step (D={d})": lstm,
        **{
            f"ASC {metric}, {system.asc[metric].num_anchors} anchors (D={d})": (
                lambda check=check: check(latents())
            )
            for metric, check in system.asc.items()
        },
        f"TSC step (D={d})": lambda: tsc.step(latents(), actions()),
        f"policy head (D={d}+{GOAL_DIM})": lambda: act(latents(), goals()),
        f"RL path: encoder+ASC+TSC+policy (D={d})": rl_path,
        f"planning path: encoder+decoder+planner (D={d})": planning_path,
    }


def all_calls(
    systems: list[System], nature: nn.Module, scenes: Scenes, batch: int
) -> dict[str, Call]:
    """Every row's call at ``batch``: the Nature-CNN, the planner, then each system's."""
    calls = {
        "Nature-CNN encoder (reference)": encoder_call(nature, scenes, batch),
        "planner: A* on 64x64 BEV": planner_call(scenes, batch),
    }
    for system in systems:
        calls.update(system_calls(system, scenes, batch))
    return calls


def measure(
    systems: list[System],
    nature: nn.Module,
    scenes: Scenes,
    *,
    batch: int = THROUGHPUT_BATCH,
    cores: int | None = None,
    seconds: float = SECONDS,
) -> dict[str, dict[str, Any]]:
    """Batch-1 latency with 1 and ``cores`` threads and batch-``batch`` throughput with
    ``cores`` threads, for every row.

    Returns:
        ``{row: {"batch1_1thread": latency, "batch1_all_cores": latency,
        "batch{batch}_all_cores": latency + "frames_per_s"}}``, each latency with the
        ``"other_cores"`` other processes used meanwhile (:class:`OtherLoad`).
    """
    cores = cores or os.cpu_count() or 1
    settings = [("batch1_1thread", 1, 1), ("batch1_all_cores", 1, cores)]
    settings.append((f"batch{batch}_all_cores", batch, cores))
    rows: dict[str, dict[str, Any]] = {}
    with torch.inference_mode(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for key, size, n_threads in settings:
            with threads(n_threads):
                for name, call in all_calls(systems, nature, scenes, size).items():
                    load = OtherLoad()
                    result: dict[str, Any] = latency(call, seconds=seconds)
                    result["other_cores"] = load.cores()
                    if size > 1:
                        result["frames_per_s"] = 1e3 * size / result["median_ms"]
                    rows.setdefault(name, {})[key] = result
    return rows


def markdown_table(rows: dict[str, dict[str, Any]], cores: int, batch: int) -> str:
    """The rows of :func:`measure` as a Markdown table, "median (p90)" milliseconds; a ``*``
    marks a figure measured while other processes used more than ``BUSY_CORES`` cores."""
    flagged = False

    def cell(r: dict[str, Any], text: str) -> str:
        nonlocal flagged
        busy = (r.get("other_cores") or 0.0) > BUSY_CORES
        flagged |= busy
        return text + " *" if busy else text

    def ms(r: dict[str, Any]) -> str:
        return cell(r, f"{r['median_ms']:.3g} ({r['p90_ms']:.3g})")

    lines = [
        f"| module | ms batch 1 (1 thread) | ms batch 1 ({cores} threads) "
        f"| frames/s batch {batch} |",
        "|---|---|---|---|",
    ]
    for name, r in rows.items():
        throughput = r[f"batch{batch}_all_cores"]
        frames = cell(throughput, f"{throughput['frames_per_s']:,.0f}")
        lines.append(
            f"| {name} | {ms(r['batch1_1thread'])} | {ms(r['batch1_all_cores'])} | {frames} |"
        )
    if flagged:
        lines.append(f"\n\\* other processes used more than {BUSY_CORES} cores meanwhile")
    return "\n".join(lines)


def bev_modules() -> dict[str, Any]:
    """Runs :func:`measure` at the thesis sizes, prints the Markdown table, returns the JSON."""
    torch.manual_seed(0)
    scenes = make_scenes()
    systems = [System.build(d) for d in DIMS]
    nature = NatureCNN(in_channels=3, embedding_dim=512).eval()
    cores = os.cpu_count() or 1
    load, start = OtherLoad(), time.perf_counter()
    rows = measure(systems, nature, scenes, cores=cores)
    wall_s, others = time.perf_counter() - start, load.cores()
    print(markdown_table(rows, cores, THROUGHPUT_BATCH))
    if others is not None and others > BUSY_CORES:
        print(
            f"warning: other processes used {others:.2f} cores on average during the run; "
            "the figures (the multi-threaded ones most) are slower than on an idle machine"
        )
    return {
        "threads": {"single": 1, "all_cores": cores},
        "throughput_batch": THROUGHPUT_BATCH,
        "dims": list(DIMS),
        "num_anchors": NUM_ANCHORS,
        "scenes": SCENES,
        "town_seed": TOWN_SEED,
        "goal_range_m": list(GOAL_RANGE_M),
        "seconds_per_measurement": SECONDS,
        "warmup_calls": WARMUP,
        "fpv": FPV,
        "bev": BEV,
        "measure_wall_s": wall_s,
        "other_processes_cores_mean": others,
        "modules": rows,
        "note": NOTE,
    }
