"""Tests compose the real root configs (conf/) with tiny overrides."""

from __future__ import annotations

import contextlib
import importlib
import logging
import os
import random
import signal
import subprocess
import sys
import tempfile
import tomllib
import traceback
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import DictConfig, open_dict

from navlab.storage import ShardWriter

CONF = Path(__file__).resolve().parent.parent / "conf"


def group_options(group: str) -> list[str]:
    """The option names of a config group: the file names are the registry."""
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


@pytest.fixture
def compose_cfg(tmp_path):
    """compose_cfg(root, overrides) -> the composed config, with paths under tmp_path."""

    def _compose(root: str, overrides: list[str] | None = None) -> DictConfig:
        GlobalHydra.instance().clear()
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            data_dir = f"++paths.data_dir={tmp_path / 'data'}"
            cfg = compose(root, overrides=[data_dir, *(overrides or [])])
        with open_dict(cfg):
            cfg.paths.output_dir = str(tmp_path / "run")
        return cfg

    yield _compose
    GlobalHydra.instance().clear()


@pytest.fixture
def one_torch_thread():
    """One torch thread, as navlab-rl and navlab-data run (conf/rl.yaml, conf/data.yaml threads):
    in-process RL tests that play ALE and run a CNN took 10-16x longer with 2 threads on 2 cores
    that another process also used."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


PLAY_COLUMNS = {"reward": np.float32, "terminal": bool, "truncated": bool, "episode": np.int64}


def write_game(root, episode_lengths, *, value_offset=0, frame_shape=(8, 8), shard_size=37):
    """Writes a synthetic play dataset whose frame i is filled with (value_offset + i) % 256."""
    with ShardWriter(
        root, frame_shape=frame_shape, columns=PLAY_COLUMNS, shard_size=shard_size
    ) as w:
        i = 0
        for ep, n in enumerate(episode_lengths):
            values = (value_offset + i + np.arange(n)) % 256
            frames = np.broadcast_to(values[:, None, None], (n, *frame_shape)).astype(np.uint8)
            terminal = np.zeros(n, bool)
            terminal[-1] = True
            w.extend(
                frames,
                reward=np.zeros(n, np.float32),
                terminal=terminal,
                truncated=np.zeros(n, bool),
                episode=np.full(n, ep),
            )
            i += n


def yaw_pose(yaw: float, x: float, y: float, z: float = 0.0) -> np.ndarray:
    """A 4x4 pose: a rotation of ``yaw`` radians about z, then the translation (x, y, z)."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = [x, y, z]
    return T


# -- The console scripts in this process -------------------------------------------------------
# A navlab-* subprocess pays ~3-5 s of interpreter start and torch/lightning imports before its
# Hydra app runs; run_cli calls the same entry function here and gives back what the process
# would have: its exit status and its output. Keep a real subprocess for what only a process
# shows (a kill and resume, the installed script itself).

BIN = Path(sys.executable).parent
PYPROJECT = CONF.parent / "pyproject.toml"


def cli_entry(command: str) -> Callable[[], None]:
    """The function that console script ``command`` runs ([project.scripts] of pyproject.toml).

    Raises:
        KeyError: ``command`` is not one of the project's console scripts.
    """
    with open(PYPROJECT, "rb") as f:
        scripts = tomllib.load(f)["project"]["scripts"]
    if command not in scripts:
        raise KeyError(f"{command}: not in [project.scripts] of {PYPROJECT} ({sorted(scripts)})")
    module, _, name = scripts[command].partition(":")
    return getattr(importlib.import_module(module), name)


@contextlib.contextmanager
def _fd_captured(fd: int, stream: str) -> Iterator[list[str]]:
    """Sends file descriptor ``fd`` and ``sys.<stream>`` to a temporary file, so that native
    code and worker processes are captured too; the list holds the text once the block ends."""
    text: list[str] = []
    getattr(sys, stream).flush()
    saved_stream, saved_fd = getattr(sys, stream), os.dup(fd)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), fd)
        replacement = open(  # noqa: SIM115 - closed with the block below
            fd, "w", buffering=1, encoding="utf-8", errors="replace", closefd=False
        )
        setattr(sys, stream, replacement)
        try:
            yield text
        finally:
            replacement.flush()
            setattr(sys, stream, saved_stream)
            os.dup2(saved_fd, fd)
            os.close(saved_fd)
            tmp.seek(0)
            text.append(tmp.read().decode("utf-8", errors="replace"))


def _logging_state() -> dict[logging.Logger, tuple]:
    loggers = [logging.getLogger(), *logging.Logger.manager.loggerDict.values()]
    return {
        lg: (lg.level, list(lg.handlers), list(lg.filters), lg.propagate, lg.disabled)
        for lg in loggers
        if isinstance(lg, logging.Logger)
    }


def _restore_logging(saved: dict[logging.Logger, tuple], disable: int) -> None:
    """Puts back each logger's level, handlers and filters; closes the handlers a run added
    (Hydra's console and <job>.log handlers) wherever they are."""
    before = {h for state in saved.values() for h in state[1]}
    for lg, state in _logging_state().items():
        for handler in state[1]:
            if handler not in before:
                lg.removeHandler(handler)
                handler.close()
        if lg in saved:
            lg.level, handlers, filters, lg.propagate, lg.disabled = saved[lg]
            lg.handlers[:], lg.filters[:] = handlers, filters
    logging.disable(disable)


def _deterministic_algorithms() -> tuple[bool, bool]:
    return (
        torch.are_deterministic_algorithms_enabled(),
        torch.is_deterministic_algorithms_warn_only_enabled(),
    )


@contextlib.contextmanager
def _isolated_process_state() -> Iterator[None]:
    """Restores what a navlab app changes for the rest of its process: argv, cwd, environment
    (PL_GLOBAL_SEED, CUBLAS_WORKSPACE_CONFIG, hydra.job.env_set), torch threads and determinism,
    the global RNGs, warning filters, logging (Hydra's dictConfig, navlab.cli._setup) and the
    signal handlers (Lightning's); Hydra's global state is cleared before and after."""
    argv, cwd, environ = list(sys.argv), os.getcwd(), dict(os.environ)
    threads = torch.get_num_threads()
    deterministic = _deterministic_algorithms()
    # Lightning's seed_everything seeds numpy's legacy global generator.
    rng = (random.getstate(), np.random.get_state(), torch.random.get_rng_state())  # noqa: NPY002
    signals = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    logs, disable = _logging_state(), logging.root.manager.disable
    GlobalHydra.instance().clear()
    try:
        with warnings.catch_warnings():
            yield
    finally:
        GlobalHydra.instance().clear()
        _restore_logging(logs, disable)
        for s, handler in signals.items():
            signal.signal(s, handler)
        random.setstate(rng[0])
        np.random.set_state(rng[1])  # noqa: NPY002
        torch.random.set_rng_state(rng[2])
        if deterministic != _deterministic_algorithms():  # the call imports torch._inductor
            torch.use_deterministic_algorithms(deterministic[0], warn_only=deterministic[1])
        torch.set_num_threads(threads)
        for key in set(os.environ) - set(environ):
            del os.environ[key]
        os.environ.update(environ)
        os.chdir(cwd)
        sys.argv[:] = argv


def run_cli(command: str, *overrides: str) -> subprocess.CompletedProcess:
    """Runs console script ``command`` (e.g. ``navlab-rl``) with Hydra ``overrides`` in this
    process, as ``subprocess.run([BIN / command, *overrides], capture_output=True, text=True)``
    would run it.

    Args:
        command: a [project.scripts] name of pyproject.toml.
        *overrides: its command-line arguments.

    Returns:
        The exit status (``sys.exit``'s code; 0 when the app returns; 1 and the traceback on
        stderr for an exception that escapes Hydra) and the text written to stdout and stderr,
        at the file-descriptor level.
    """
    entry = cli_entry(command)
    args = [str(BIN / command), *overrides]
    with (
        _isolated_process_state(),
        _fd_captured(1, "stdout") as out,
        _fd_captured(2, "stderr") as err,
    ):
        sys.argv[:] = args
        try:
            entry()
            code = 0
        except SystemExit as exit_:
            code = exit_.code if isinstance(exit_.code, int) else int(exit_.code is not None)
            if isinstance(exit_.code, str):
                print(exit_.code, file=sys.stderr)
        except Exception:
            traceback.print_exc()
            code = 1
    return subprocess.CompletedProcess(args, code, out[0], err[0])
