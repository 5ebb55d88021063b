"""Console entry points; each is a Hydra app over a root config in ``conf/``.

This is the only module that reads the whole config: it turns config nodes into plain arguments
for the factories and classes it calls.
"""

from __future__ import annotations

import functools
import logging
import os
import sys
import warnings
from collections.abc import Callable
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

CONF = str(Path(__file__).resolve().parent.parent / "conf")
log = logging.getLogger("navlab")


def _reports_errors(app: Callable[[DictConfig], None]) -> Callable[[DictConfig], None]:
    """Turns a bad-input error into one line on stderr and exit status 2.

    Set ``NAVLAB_TRACEBACK=1`` to see the whole traceback instead.
    """

    @functools.wraps(app)
    def run(cfg: DictConfig) -> None:
        try:
            app(cfg)
        except (ValueError, FileNotFoundError, FileExistsError, KeyError) as err:
            if os.environ.get("NAVLAB_TRACEBACK"):
                raise
            message = err.args[0] if isinstance(err, KeyError) and err.args else err
            line = "; ".join(part.strip() for part in str(message).splitlines() if part.strip())
            print(f"{Path(sys.argv[0]).name}: error: {line}", file=sys.stderr)
            sys.exit(2)

    return run


def _setup(threads: int | None) -> None:
    """Sets torch's thread count and leaves console logging to Hydra's handlers alone."""
    import lightning  # noqa: F401 - imported here so that its log handler exists to remove
    import torch

    torch.set_num_threads(threads or os.cpu_count() or 1)
    # Lightning 2.6 on torch 2.14 warns about its own use of a torch pytree API on every run.
    warnings.filterwarnings("ignore", message=r".*isinstance\(treespec, LeafSpec\)")
    # Lightning adds its own stderr handler and still propagates to Hydra's: every line twice.
    logging.getLogger("lightning").handlers.clear()
    # ... and advertises a cloud service at the start of every fit.
    logging.getLogger("lightning.pytorch.utilities.rank_zero").addFilter(
        lambda record: "Tip:" not in record.getMessage()
    )


def _pretrain_run_dir(cfg: DictConfig) -> tuple[Path, bool]:
    """Returns (run directory, whether it resumes); a resumed run goes on in its own directory."""
    from navlab.tracking import find_resume_dir
    from navlab.tracking.runs import LAST_CHECKPOINT

    run_dir = Path(cfg.paths.output_dir)
    resume_dir = find_resume_dir(cfg.resume, run_dir.parent)
    if resume_dir is not None:
        OmegaConf.update(cfg, "paths.output_dir", str(resume_dir))
        log.info("resuming %s", resume_dir)
        return resume_dir, True
    if (run_dir / LAST_CHECKPOINT).exists():
        raise FileExistsError(
            f"{run_dir} already holds a run: continue it with resume={run_dir} "
            "or write elsewhere (hydra.run.dir=...)"
        )
    return run_dir, False


def _fit(cfg: DictConfig, module, datamodule, run_dir: Path, resume: bool) -> dict:
    """Trains ``module`` and leaves ``checkpoints/last.ckpt``; returns the derived run sizes."""
    from hydra.utils import instantiate
    from lightning.pytorch.callbacks import ModelCheckpoint

    from navlab.pretrain.checkpointing import AtomicCheckpointIO
    from navlab.pretrain.schedule import training_length
    from navlab.tracking.runs import LAST_CHECKPOINT

    datamodule.setup("fit")
    per_epoch = len(datamodule.train_order)
    epochs, steps = training_length(cfg.trainer.max_epochs, cfg.trainer.max_steps, per_epoch)
    sizes = {
        "batch_size": datamodule.batch_size,
        "batches_per_epoch": per_epoch,
        "max_epochs": epochs,
        "max_steps": steps,
    }
    log.info("derived sizes: %s", sizes)
    last = run_dir / LAST_CHECKPOINT
    trainer = instantiate(
        cfg.trainer,
        max_epochs=epochs,
        max_steps=steps,
        default_root_dir=str(run_dir),
        plugins=[AtomicCheckpointIO()],
        logger=[instantiate(node) for node in cfg.logger.values()],
        callbacks=[
            ModelCheckpoint(
                dirpath=last.parent,
                save_last=True,
                save_top_k=0,
                every_n_train_steps=cfg.checkpoint.every_n_train_steps,
            )
        ],
    )
    trainer.fit(
        module, datamodule=datamodule, ckpt_path=last if resume else None, weights_only=True
    )
    trainer.save_checkpoint(last, weights_only=False)
    return sizes


def _probe(cfg: DictConfig, artifact: Path, datamodule, run_dir: Path) -> dict:
    """Value probe of the written encoder on the held-out episodes of each game; prints a table.

    The games are the training data's (``datamodule``) unless ``probe.games`` names others.
    """
    from hydra.utils import instantiate

    from navlab.encoders import load_encoder
    from navlab.probes import probe_play

    p = cfg.probe
    if p.games is not None:
        datamodule = instantiate(cfg.data.datamodule, games=list(p.games))
    train, held_out = datamodule.split()
    results = probe_play(
        load_encoder(artifact),
        datamodule.prepare(),
        train,
        held_out,
        task_names=list(datamodule.games),
        frame_stack=datamodule.frame_stack,
        max_frames=p.max_frames,
        seed=cfg.seed,
        plot_dir=run_dir,
        gamma=p.gamma,
        truncate=p.truncate,
        truncate_gap=p.truncate_gap,
    )
    for game in datamodule.games:
        r = results.get(game)
        if r is None:
            print(f"value probe {game}: skipped (too few rewarded frames on a side)")
        else:
            print(
                f"value probe {game}: held-out R^2 {r['r2']:.4f} "
                f"({r['fit_frames']} fit / {r['test_frames']} held-out frames)"
            )
    return results


@hydra.main(version_base="1.3", config_path=CONF, config_name="pretrain")
@_reports_errors
def pretrain(cfg: DictConfig) -> None:
    """``navlab-pretrain``: train an encoder with one objective and write ``encoder.pt``."""
    import lightning as L
    from hydra.utils import instantiate

    from navlab.encoders import save_encoder
    from navlab.pretrain import EncoderPretrainModule, check_artifact
    from navlab.tracking import write_run_manifest

    _setup(cfg.threads)
    run_dir, resume = _pretrain_run_dir(cfg)
    L.seed_everything(cfg.seed, workers=True)
    module = EncoderPretrainModule(
        instantiate(cfg.encoder),
        instantiate(cfg.objective.criterion),
        instantiate(cfg.optimizer),
        lr_final_factor=cfg.lr_final_factor,
    )
    datamodule, dataset_hash, sizes, probe = None, None, {}, {}
    if cfg.objective.train or (cfg.probe.enabled and cfg.probe.games is None):
        datamodule = instantiate(cfg.data.datamodule)
        dataset_hash = datamodule.prepare().content_hash
    if cfg.objective.train:
        sizes = _fit(cfg, module, datamodule, run_dir, resume)
    artifact = save_encoder(
        run_dir / "encoder.pt",
        module.encoder,
        OmegaConf.to_container(cfg.encoder, resolve=True),
        dataset_hash=dataset_hash,
        metadata={"objective": cfg.objective.name, "seed": cfg.seed},
    )
    diff = check_artifact(
        module.encoder, artifact, in_channels=cfg.encoder.in_channels, seed=cfg.seed
    )
    if cfg.probe.enabled:
        probe = _probe(cfg, artifact, datamodule, run_dir)
    OmegaConf.save(cfg, run_dir / "config.yaml", resolve=True)
    write_run_manifest(
        run_dir,
        task="pretrain",
        config=OmegaConf.to_container(cfg, resolve=True),
        inputs={"dataset": dataset_hash} if dataset_hash else {},
        outputs={"encoder": str(artifact), "reload_max_abs_diff": diff, **sizes, "probe": probe},
    )
    print(f"encoder: {artifact} (reloaded with load_encoder: max |embedding diff| = {diff:g})")
    print(f"logs:    {run_dir}")


@hydra.main(version_base="1.3", config_path=CONF, config_name="data")
@_reports_errors
def data(cfg: DictConfig) -> None:
    """``navlab-data``: record (``data=atari_play``) or import (``data=dqn_replay``) play data."""
    from navlab.envs.atari import import_dqn_replay, record_play
    from navlab.tracking import write_run_manifest

    _setup(cfg.threads)
    d = cfg.data
    root = Path(d.root)
    made = {}
    if "source" in d:
        if len(d.games) != 1:
            raise ValueError(f"data.games: importing {d.source} needs exactly one game name")
        game = d.games[0]
        checkpoints = None if d.checkpoints is None else list(d.checkpoints)
        out = import_dqn_replay(
            d.source, root / game, game=game, shard_size=d.shard_size, checkpoints=checkpoints
        )
        made[game] = str(out)
    else:
        for game in d.games:
            out = record_play(
                game,
                root / game,
                num_frames=d.frames_per_game,
                agent=d.agent,
                seed=cfg.seed,
                shard_size=d.shard_size,
                num_envs=d.num_envs,
                repeat_action_probability=d.sticky_action_prob,
            )
            made[game] = str(out)
    for game, out in made.items():
        log.info("%s: %s", game, out)
    # The datamodule node belongs to navlab-pretrain (it names the objective's sampler).
    recording = {
        k: OmegaConf.to_container(v, resolve=True) if OmegaConf.is_config(v) else v
        for k, v in ((k, d[k]) for k in d if k != "datamodule")
    }
    write_run_manifest(
        cfg.paths.output_dir,
        task="data",
        outputs=made,
        config={"seed": cfg.seed, "data": recording},
    )
    print(f"datasets: {root} ({', '.join(d.games)})")


@hydra.main(version_base="1.3", config_path=CONF, config_name="rl")
@_reports_errors
def rl(cfg: DictConfig) -> None:
    """``navlab-rl``: PPO on a frozen encoder's embeddings; writes metrics and a checkpoint."""
    import torch
    from torchrl.envs import TransformedEnv

    from navlab.rl import FrozenEncoder, make_env
    from navlab.rl.ppo import LAST_CHECKPOINT, ppo_config, train_ppo
    from navlab.storage.atomic import sha256_file
    from navlab.tracking import write_run_manifest

    _setup(cfg.threads)
    # TorchRL logs each storage allocation at INFO, in colour, between the progress lines.
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    run_dir = Path(cfg.paths.output_dir)
    if (run_dir / LAST_CHECKPOINT).exists():
        raise FileExistsError(f"{run_dir} already holds a run: write elsewhere (hydra.run.dir=...)")
    if OmegaConf.is_missing(cfg.encoder, "artifact"):
        raise ValueError("encoder.artifact: required, e.g. encoder.artifact=path/to/encoder.pt")
    artifact = Path(cfg.encoder.artifact)
    if not artifact.is_file():
        raise FileNotFoundError(f"encoder.artifact: no encoder artifact at {artifact}")
    ppo = ppo_config(OmegaConf.to_container(cfg.ppo, resolve=True))
    torch.manual_seed(cfg.seed)
    e = cfg.env
    base = make_env(
        e.game,
        num_envs=e.num_envs,
        seed=cfg.seed,
        frame_stack=e.frame_stack,
        episodic_life=e.episodic_life,
        reward_clipping=e.reward_clipping,
        repeat_action_probability=e.repeat_action_probability,
        max_num_frames_per_episode=e.max_num_frames_per_episode,
        num_threads=e.num_threads,
    )
    try:
        # Checks the artifact's input shape against the env's pixels before anything trains.
        env = TransformedEnv(
            base, FrozenEncoder(artifact, num_stack=e.embedding_stack, device=cfg.encoder.device)
        )
    except BaseException:
        base.close()
        raise
    summary = train_ppo(env, ppo, run_dir)
    OmegaConf.save(cfg, run_dir / "config.yaml", resolve=True)
    write_run_manifest(
        run_dir,
        task="rl",
        config=OmegaConf.to_container(cfg, resolve=True),
        inputs={"encoder": sha256_file(artifact)},
        outputs=summary,
    )
    print(
        f"trained {summary['frames']} frames in {summary['wall_s']:.1f} s "
        f"({summary['steps_per_s']:.0f} steps/s)"
    )
    print(f"metrics:    {summary['metrics']}")
    print(f"checkpoint: {summary['checkpoint']}")
