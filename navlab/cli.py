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
from typing import TYPE_CHECKING

import hydra
from omegaconf import DictConfig, OmegaConf

if TYPE_CHECKING:
    import torch
    from torchrl.envs import EnvBase

CONF = str(Path(__file__).resolve().parent.parent / "conf")
log = logging.getLogger("navlab")


class JobFailed(Exception):
    """A multirun job's bad-input error, as one line; Hydra lists it and runs the other jobs."""


def _in_multirun() -> bool:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


def _reports_errors(app: Callable[[DictConfig], None]) -> Callable[[DictConfig], None]:
    """Turns a bad-input error into one line on stderr and exit status 2; in a multirun, into
    the job's failure (:class:`JobFailed`), so that the other jobs still run.

    Set ``NAVLAB_TRACEBACK=1`` to see the whole traceback instead.
    """

    @functools.wraps(app)
    def run(cfg: DictConfig) -> None:
        try:
            app(cfg)
        except (
            ValueError,
            FileNotFoundError,
            FileExistsError,
            KeyError,
            ImportError,
            ConnectionError,
            TimeoutError,
        ) as err:
            if os.environ.get("NAVLAB_TRACEBACK"):
                raise
            message = err.args[0] if isinstance(err, KeyError) and err.args else err
            line = "; ".join(part.strip() for part in str(message).splitlines() if part.strip())
            if _in_multirun():
                # Hydra records an Exception as this job's failure, runs the other jobs, then
                # exits non-zero; SystemExit would end the whole sweep here.
                raise JobFailed(line) from None
            print(f"{Path(sys.argv[0]).name}: error: {line}", file=sys.stderr)
            sys.exit(2)

    return run


def _setup(threads: int | None) -> None:
    """Sets torch's thread count and leaves console logging to Hydra's handlers alone.

    ``threads`` null: ``OMP_NUM_THREADS`` where it is set (joblib's workers get cores / jobs, so
    ``hydra/launcher=joblib`` does not oversubscribe), else every core.
    """
    import lightning  # noqa: F401 - imported here so that its log handler exists to remove
    import torch

    omp = os.environ.get("OMP_NUM_THREADS", "")
    torch.set_num_threads(threads or (int(omp) if omp.isdigit() else 0) or os.cpu_count() or 1)
    # Lightning 2.6 on torch 2.14 warns about its own use of a torch pytree API on every run.
    warnings.filterwarnings("ignore", message=r".*isinstance\(treespec, LeafSpec\)")
    # ... and that a mid-epoch resume is unreliable: navlab's datamodules give a resumed epoch
    # the rest of the batches it would have had (datamodules/atari_play.py, EpochBatches).
    warnings.filterwarnings("ignore", message=r"You're resuming from a checkpoint that ended")
    # ... and about modules in eval mode: a frozen encoder (objective.freeze_encoder) stays in
    # eval mode on purpose, keeping the artifact's batch-norm statistics.
    warnings.filterwarnings("ignore", message=r"Found \d+ module\(s\) in eval mode")
    # Lightning adds its own stderr handler and still propagates to Hydra's: every line twice.
    logging.getLogger("lightning").handlers.clear()
    # ... and advertises a cloud service at the start of every fit.
    logging.getLogger("lightning.pytorch.utilities.rank_zero").addFilter(
        lambda record: "Tip:" not in record.getMessage()
    )


def _run_dir(cfg: DictConfig, checkpoint: Path) -> tuple[Path, bool] | None:
    """Returns (run directory, whether it resumes); a resumed run goes on in its own directory.
    None with ``resume=auto`` when the run directory holds this very run, finished (a re-run
    sweep skips its completed jobs).

    Args:
        cfg: the app's config; ``paths.output_dir`` becomes the resumed run's directory.
        checkpoint: the task's last checkpoint, relative to a run directory.
    """
    from navlab.tracking import find_resume_dir
    from navlab.tracking.runs import AUTO, finished_run

    run_dir = Path(cfg.paths.output_dir)
    if cfg.resume == AUTO and finished_run(run_dir, OmegaConf.to_container(cfg, resolve=True)):
        log.info("%s: finished with these settings; nothing to do", run_dir)
        print(f"finished already: {run_dir}")
        return None
    resume_dir = find_resume_dir(cfg.resume, run_dir.parent, checkpoint, run_dir)
    if resume_dir is not None:
        OmegaConf.update(cfg, "paths.output_dir", str(resume_dir))
        log.info("resuming %s", resume_dir)
        return resume_dir, True
    if (run_dir / checkpoint).exists():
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
        logger=[
            instantiate(node, **({"resume": resume} if key == "wandb" else {}))
            for key, node in cfg.logger.items()
        ],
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


def _probe(
    cfg: DictConfig, artifact: Path, datamodule, run_dir: Path
) -> tuple[dict, dict[str, str]]:
    """Value probe of the written encoder per game of ``probe.games``; prints a table.

    A game of the training data (``data.datamodule.games``) is fit on its training episodes and
    scored on its validation episodes, which pretraining never trains on. Any other game is a
    transfer probe: its play data (under ``probe.root``, default the training data's root) was
    recorded but never pretrained on, and its episodes are split by a seeded draw of
    ``probe.test_fraction`` of them for scoring. Each result names its game's
    dataset hash and whether the encoder was pretrained on that game; a held-out game whose
    recording is one the encoder was pretrained on is refused.

    Args:
        cfg: navlab-pretrain's config.
        artifact: the written encoder.pt.
        datamodule: the training data's datamodule, or None when no training game is probed
            and the objective does not train.
        run_dir: where the PCA pictures go.

    Returns:
        (game -> probe result, input hashes: ``probe:<game>`` -> the dataset hash of each
        probed game, ``dataset:<game>`` -> that of each game the encoder was pretrained on).
    """
    from hydra.utils import instantiate

    from navlab.encoders import load_encoder
    from navlab.probes.play_probe import probe_games

    p = cfg.probe
    training = list(cfg.data.datamodule.games)
    games = training if p.games is None else list(p.games)
    heldout = [g for g in games if g not in training]
    pretrained = {}
    if cfg.objective.train:
        member_hashes = (d.content_hash for d in datamodule.prepare().datasets)
        pretrained = dict(zip(datamodule.games, member_hashes, strict=True))
    sources = []
    if len(heldout) < len(games):  # the training games' own split; kept: those asked for
        sources.append(datamodule)
    if heldout:
        if not 0.0 < p.test_fraction < 1.0:
            raise ValueError(f"probe.test_fraction: expected (0, 1), got {p.test_fraction}")
        where = {} if p.root is None else {"root": p.root}
        sources.append(
            instantiate(cfg.data.datamodule, games=heldout, val_fraction=p.test_fraction, **where)
        )
    results, hashes = probe_games(
        load_encoder(artifact),
        sources,
        games=games,
        pretrained=pretrained,
        max_frames=p.max_frames,
        seed=cfg.seed,
        plot_dir=run_dir,
        gamma=p.gamma,
        truncate=p.truncate,
        truncate_gap=p.truncate_gap,
    )
    for game in games:
        r = results.get(game)
        if r is None:
            print(f"value probe {game}: skipped (too few rewarded frames on a side)")
        else:
            role = "pretrained on" if r["pretrained_on"] else "held out of pretraining"
            print(
                f"value probe {game} ({role}): held-out R^2 {r['r2']:.4f} "
                f"({r['fit_frames']} fit / {r['test_frames']} held-out frames)"
            )
    return results, hashes


@hydra.main(version_base="1.3", config_path=CONF, config_name="pretrain")
@_reports_errors
def pretrain(cfg: DictConfig) -> None:
    """``navlab-pretrain``: train an encoder with one objective and write ``encoder.pt``."""
    import lightning as L
    from hydra.utils import instantiate

    from navlab.encoders import load_encoder, save_encoder
    from navlab.pretrain import EncoderPretrainModule, check_artifact
    from navlab.tracking import write_run_manifest
    from navlab.tracking.runs import LAST_CHECKPOINT

    _setup(cfg.threads)
    artifact = _encoder_artifact(cfg)
    if (placed := _run_dir(cfg, LAST_CHECKPOINT)) is None:
        return
    run_dir, resume = placed
    L.seed_everything(cfg.seed, workers=True)
    if cfg.objective.name == "mdn_rnn":
        _pretrain_memory(cfg, run_dir, resume)
        return
    encoder = instantiate(cfg.encoder) if artifact is None else load_encoder(artifact)
    criterion = instantiate(cfg.objective.criterion)
    module = EncoderPretrainModule(
        encoder,
        criterion,
        instantiate(cfg.optimizer),
        lr_final_factor=cfg.lr_final_factor,
        freeze_encoder=cfg.objective.get("freeze_encoder", False),
    )
    bev_probe = cfg.data.get("bev_probe")
    datamodule, dataset_hash, sizes, probe, probed = None, None, {}, {}, {}
    probes_training = cfg.probe.games is None or set(cfg.probe.games) & set(
        cfg.data.datamodule.games
    )
    if cfg.objective.train or (cfg.probe.enabled and (bev_probe or probes_training)):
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
    heads = _save_heads(criterion, run_dir, dataset_hash)
    if cfg.probe.enabled and bev_probe:
        probe = _bev_probe(cfg, module.encoder, heads, run_dir, dataset_hash)
    elif cfg.probe.enabled:
        probe, probed = _probe(cfg, artifact, datamodule, run_dir)
    OmegaConf.save(cfg, run_dir / "config.yaml", resolve=True)
    write_run_manifest(
        run_dir,
        task="pretrain",
        config=OmegaConf.to_container(cfg, resolve=True),
        inputs={**({"dataset": dataset_hash} if dataset_hash else {}), **probed},
        outputs={
            "encoder": str(artifact),
            **{name: str(path) for name, (path, _) in heads.items()},
            "reload_max_abs_diff": diff,
            **sizes,
            "probe": probe,
        },
    )
    print(f"encoder: {artifact} (reloaded with load_encoder: max |embedding diff| = {diff:g})")
    for name, (path, _) in heads.items():
        print(f"{name}: {path}")
    print(f"logs:    {run_dir}")


def _encoder_artifact(cfg: DictConfig) -> Path | None:
    """With ``encoder=artifact`` (a decoder-only fit on an earlier run's ``encoder.pt``): the
    artifact, after making ``cfg.encoder`` its own config, so that the run's config is complete
    from the start and its encoder.pt rebuilds like the original; else None."""
    from navlab.encoders import read_artifact

    if "artifact" not in cfg.encoder:
        return None
    if OmegaConf.is_missing(cfg.encoder, "artifact"):
        raise ValueError("encoder.artifact: required with encoder=artifact, e.g. .../encoder.pt")
    path = Path(cfg.encoder.artifact)
    if not path.is_file():
        raise FileNotFoundError(f"encoder.artifact: no encoder artifact at {path}")
    stored = read_artifact(path)["config"]
    channels = stored.get("in_channels", cfg.data.channels)
    if channels != cfg.data.channels:
        raise ValueError(
            f"encoder.artifact: {path} takes {channels} channels, data={cfg.data.channels}"
        )
    OmegaConf.update(cfg, "encoder", stored, merge=False, force_add=True)
    OmegaConf.update(cfg, "encoder.in_channels", channels, force_add=True)
    return path


def _save_heads(
    criterion: torch.nn.Module, run_dir: Path, dataset_hash: str | None
) -> dict[str, tuple[Path, torch.nn.Module]]:
    """Writes the criterion's heads beside encoder.pt: ``decoder.pt`` (embedding -> BEV logits,
    for planning and the BEV probe) and ``classifier.pt`` (embedding -> road-class logits)."""
    from navlab.encoders import save_encoder

    heads = {}
    if hasattr(criterion, "bev_head"):
        heads["decoder"] = criterion.bev_head()
    if hasattr(criterion, "classifier_head"):
        heads["classifier"] = criterion.classifier_head()
    return {
        name: (save_encoder(run_dir / f"{name}.pt", h, h.config, dataset_hash=dataset_hash), h)
        for name, h in heads.items()
    }


def _bev_probe(
    cfg: DictConfig,
    encoder: torch.nn.Module,
    heads: dict[str, tuple[Path, torch.nn.Module]],
    run_dir: Path,
    dataset_hash: str | None,
) -> dict:
    """``data.bev_probe``: the BEV world model's held-out evaluation (thesis Fig. 2.5) and the
    ASC anchors (``anchors.pt``, eq. 2.7) from the training split's labelled frames."""
    import numpy as np

    from navlab.probes.bev_eval import bev_table, evaluate_bev, write_report
    from navlab.rl.robustness import build_anchors, save_anchors
    from navlab.storage import FrameDataset

    p = cfg.data.bev_probe
    root = Path(cfg.data.root)
    train = FrameDataset(root / p.train_split)
    held_out = FrameDataset(root / p.split)
    rng = np.random.default_rng(cfg.seed)
    pool = np.sort(rng.permutation(len(train))[: p.anchor_pool])
    asc = build_anchors(encoder, train, pool, per_class=p.anchors_per_class, seed=cfg.seed)
    save_anchors(run_dir / "anchors.pt", asc, dataset_hash=dataset_hash)
    result = evaluate_bev(
        encoder,
        train,
        held_out,
        asc,
        decoder=heads.get("decoder", (None, None))[1],
        classifier=heads.get("classifier", (None, None))[1],
        max_frames=p.max_frames,
        seed=cfg.seed,
    )
    title = f"{cfg.objective.name} on {p.split} ({cfg.data.root})"
    report = write_report(run_dir / "bev_probe", result, bev_table(result, title=title))
    print(report.read_text())
    print(f"anchors: {run_dir / 'anchors.pt'} ({asc.num_anchors} labelled embeddings)")
    return result


def _pretrain_memory(cfg: DictConfig, run_dir: Path, resume: bool) -> None:
    """``objective=mdn_rnn``: the memory model (thesis eqs. 2.5-2.6) on a frozen encoder's
    embedded sequences (``data=embedded_sequences``); writes ``memory.pt``."""
    from hydra.utils import instantiate

    from navlab.encoders import save_encoder
    from navlab.pretrain import MemoryPretrainModule
    from navlab.tracking import write_run_manifest

    datamodule = instantiate(cfg.data.datamodule)
    frames = datamodule.prepare()
    memory = OmegaConf.to_container(cfg.objective.memory, resolve=True)
    if memory["latent_dim"] is None:
        memory["latent_dim"] = frames.dim
    elif memory["latent_dim"] != frames.dim:
        raise ValueError(
            f"objective.memory.latent_dim: {memory['latent_dim']}, but the encoder "
            f"{cfg.data.encoder_artifact} embeds to {frames.dim} (leave it null)"
        )
    module = MemoryPretrainModule(
        instantiate(memory), instantiate(cfg.optimizer), lr_final_factor=cfg.lr_final_factor
    )
    sizes = _fit(cfg, module, datamodule, run_dir, resume)
    artifact = save_encoder(
        run_dir / "memory.pt",
        module.memory,
        memory,
        dataset_hash=frames.content_hash,
        metadata={"objective": "mdn_rnn", "seed": cfg.seed, "encoder": cfg.data.encoder_artifact},
    )
    OmegaConf.save(cfg, run_dir / "config.yaml", resolve=True)
    write_run_manifest(
        run_dir,
        task="pretrain",
        config=OmegaConf.to_container(cfg, resolve=True),
        inputs={"embedded_sequences": frames.content_hash},
        outputs={"memory": str(artifact), **sizes},
    )
    print(f"memory model: {artifact}")
    print(f"logs:         {run_dir}")


def _atari_play(cfg: DictConfig) -> dict[str, str]:
    """``data=atari_play``: records play data of ``data.games``, one dataset per game."""
    from navlab.envs.atari import record_play

    d = cfg.data
    return {
        game: str(
            record_play(
                game,
                Path(d.root) / game,
                num_frames=d.frames_per_game,
                agent=d.agent,
                policy=d.policy,
                policy_epsilon=d.policy_epsilon,
                seed=cfg.seed,
                shard_size=d.shard_size,
                num_envs=d.num_envs,
                repeat_action_probability=d.sticky_action_prob,
            )
        )
        for game in d.games
    }


def _dqn_replay(cfg: DictConfig) -> dict[str, str]:
    """``data=dqn_replay``: imports one game's DQN-Replay checkpoints."""
    from navlab.envs.atari import import_dqn_replay

    d = cfg.data
    if len(d.games) != 1:
        raise ValueError(f"data.games: importing {d.source} needs exactly one game name")
    game = d.games[0]
    checkpoints = None if d.checkpoints is None else list(d.checkpoints)
    out = import_dqn_replay(
        d.source, Path(d.root) / game, game=game, shard_size=d.shard_size, checkpoints=checkpoints
    )
    return {game: str(out)}


def city_config(cfg: DictConfig, name: str) -> dict:
    """The resolved ``conf/env/city/<name>.yaml``, its paths interpolated from ``cfg.paths``."""
    path = Path(CONF) / "env" / "city" / f"{name}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in path.parent.glob("*.yaml"))
        raise FileNotFoundError(f"city {name!r}: no {path} (known cities: {', '.join(known)})")
    merged = OmegaConf.merge({"paths": cfg.paths}, {"city": OmegaConf.load(path)})
    return OmegaConf.to_container(merged.city, resolve=True)


def _streetlearn_play(cfg: DictConfig) -> dict[str, str]:
    """``data=streetlearn_play``: planner play data of ``data.cities``, one dataset per city."""
    from navlab.envs.streetlearn.play import record_city_play

    d = cfg.data
    env_kwargs = OmegaConf.to_container(d.env, resolve=True)
    return {
        name: str(
            record_city_play(
                city_config(cfg, name),
                Path(d.root) / name,
                num_frames=d.frames_per_city,
                seed=cfg.seed,
                env_kwargs=env_kwargs,
                episode_steps=None if d.episode_steps is None else list(d.episode_steps),
                completion=list(d.completion),
                noise=d.noise,
                shard_size=d.shard_size,
            )
        )
        for name in d.cities
    }


def _synthetic_city(cfg: DictConfig) -> dict[str, str]:
    """``data=synthetic_city``: generates the street graph and panoramas of one city seed."""
    from navlab.envs.streetlearn.synthetic import write_city

    d = cfg.data
    generate = OmegaConf.to_container(d.generate, resolve=True)
    out = write_city(Path(d.path), d.seed, format=d.format, **generate)
    return {f"synthetic_{d.seed}": str(out)}


def _streetlearn_convert(cfg: DictConfig) -> dict[str, str]:
    """``data=streetlearn_convert``: rewrites a StreetLearn dataset in the other layout."""
    from navlab.envs.streetlearn import convert_dataset

    d = cfg.data
    out = convert_dataset(d.source, d.dest, format=d.format, min_graph_depth=d.min_graph_depth)
    return {"converted": str(out)}


def _fpv_bev(cfg: DictConfig) -> dict[str, str]:
    """``data=fpv_bev``: FPV/BEV samples of the procedural town, one dataset per split."""
    from navlab.envs.pointnav import check_unseen_towns
    from navlab.envs.pointnav.dataset import record_fpv_bev

    d = cfg.data
    town_kwargs = OmegaConf.to_container(d.town, resolve=True)
    for split, seeds in d.towns.items():
        if split != "train":
            check_unseen_towns(
                list(d.towns.train), list(seeds), radius=d.unseen_radius, town_kwargs=town_kwargs
            )
    return {
        split: str(
            record_fpv_bev(
                Path(d.root) / split,
                num_frames=d.frames_per_split,
                town_seeds=list(seeds),
                seed=cfg.seed,
                expert_fraction=d.expert_fraction,
                fpv_size=d.fpv_size,
                bev_size=d.bev_size,
                bev_metres=d.bev_metres,
                episode_s=d.episode_s,
                town_kwargs=town_kwargs,
                traffic_vehicles=d.traffic.vehicles,
                traffic_speed_mps=d.traffic.speed_mps,
                shard_size=d.shard_size,
            )
        )
        for split, seeds in d.towns.items()
    }


def _carla_fpv_bev(cfg: DictConfig) -> dict[str, str]:
    """``data=carla_fpv_bev``: FPV/BEV samples recorded in CARLA, one dataset per split."""
    from navlab.envs.pointnav.carla_source import record_carla_fpv_bev

    d = cfg.data
    return {
        split: str(
            record_carla_fpv_bev(
                Path(d.root) / split,
                num_frames=d.frames_per_split,
                host=d.host,
                port=d.port,
                town=list(towns),
                seed=cfg.seed,
                fpv_size=d.fpv_size,
                bev_size=d.bev_size,
                bev_metres=d.bev_metres,
                camera_height_m=d.camera_height_m,
                fov_deg=d.fov_deg,
                bev_fov_deg=d.bev_fov_deg,
                weather_randomise=d.weather,
                traffic_vehicles=d.traffic.vehicles,
                traffic_walkers=d.traffic.walkers,
                expert_fraction=d.expert_fraction,
                episode_s=d.episode_s,
                episodes_per_town=d.episodes_per_town,
                ego_blueprint=d.ego_blueprint,
                fps=d.fps,
                tm_port=d.tm_port,
                timeout_s=d.timeout_s,
                shard_size=d.shard_size,
            )
        )
        for split, towns in d.towns.items()
    }


def _fpv_bev_shifted(cfg: DictConfig) -> dict[str, str]:
    """``data=fpv_bev_shifted``: the street-view-like shifted set of a recorded split."""
    from navlab.envs.pointnav.shifted import write_shifted

    d = cfg.data
    root = Path(d.root)
    out = write_shifted(
        root / d.source,
        root / d.split,
        per_class=d.per_class,
        camera_height_m=d.camera_height_m,
        fov_deg=d.fov_deg,
        blur_sigma=d.blur_sigma,
        jpeg_quality=d.jpeg_quality,
        seed=cfg.seed,
        shard_size=d.shard_size,
    )
    return {d.split: str(out)}


def _embedded_sequences(cfg: DictConfig) -> dict[str, str]:
    """``data=embedded_sequences``: embeds the recordings once with the frozen encoder, filling
    the cache that ``navlab-pretrain objective=mdn_rnn`` reads."""
    from hydra.utils import instantiate

    frames = instantiate(cfg.data.datamodule).prepare()
    return {"embeddings": f"{cfg.data.datamodule.cache_dir} ({len(frames.z)} frames)"}


def _campus_synthetic(cfg: DictConfig) -> dict[str, str]:
    """``data=campus_synthetic``: synthetic campus bags with ground truth and extrinsics.json."""
    from navlab.campus import write_synthetic_session
    from navlab.storage import atomic_write_json

    d = cfg.data
    out = Path(d.out)
    truth = write_synthetic_session(
        out,
        seed=d.seed,
        cameras=d.cameras,
        seconds=d.seconds,
        still_s=d.still_s,
        width=d.width,
        height=d.height,
        image_format=d.image_format,
        formats=list(d.formats),
    )
    extrinsics = {str(k): T.tolist() for k, T in truth.T_lidar_cam.items()}
    atomic_write_json(out / "extrinsics.json", extrinsics)
    return {name: str(path) for name, path in truth.bags.items()}


def _campus_ingest(cfg: DictConfig) -> dict[str, str]:
    """``data=campus_ingest``: ROS bags -> a campus session, then its cameras' offsets."""
    import json

    from navlab.campus.ingest import ingest
    from navlab.campus.sync import estimate_offsets

    d = cfg.data
    topics = OmegaConf.to_container(d.topics, resolve=True)
    extrinsics = d.extrinsics
    if isinstance(extrinsics, str):
        path = Path(extrinsics)
        if not path.is_file():
            raise FileNotFoundError(f"data.extrinsics: no extrinsics file at {path}")
        extrinsics = json.loads(path.read_text())
    else:
        extrinsics = OmegaConf.to_container(extrinsics, resolve=True) or {}
    # Command-line overrides give string keys.
    out = ingest(
        list(d.bags),
        Path(d.out),
        cameras={int(k): v for k, v in topics["cameras"].items()},
        lidar=topics["lidar"],
        odometry=topics["odometry"],
        camera_info={int(k): v for k, v in (topics.get("camera_info") or {}).items()},
        extrinsics={int(k): v for k, v in extrinsics.items()},
        jpeg_quality=d.jpeg_quality,
        workers=d.workers,
        overwrite=d.overwrite,
    )
    offsets = estimate_offsets(out, **OmegaConf.to_container(d.sync, resolve=True))
    log.info("camera offsets (s, + camera clock = LiDAR clock): %s", offsets)
    return {"campus_session": str(out)}


def _campus_sectors(cfg: DictConfig) -> dict[str, str]:
    """``data=campus_sectors``: sectors, their maps and the sequence graph of a session."""
    from navlab.campus.sectors import SEQUENCE_GRAPH
    from navlab.campus.session import build_sectors

    d = cfg.data
    sectors = build_sectors(
        d.session,
        images_per_sector=d.images_per_sector,
        maps=OmegaConf.to_container(d.maps, resolve=True),
    )
    log.info("%d sectors", len(sectors))
    return {"sequence_graph": str(Path(d.session) / SEQUENCE_GRAPH)}


def _campus_labels(cfg: DictConfig) -> dict[str, str]:
    """``data=campus_labels``: per-scan labels.json from a labeller's masks (eq. 4.1, DBSCAN)."""
    from hydra.utils import instantiate

    from navlab.campus.labeller import DEFAULT_CATEGORIES, load_categories
    from navlab.campus.session import label_scans

    d = cfg.data
    n = label_scans(
        d.session,
        instantiate(cfg.labeller),
        load_categories(d.categories or DEFAULT_CATEGORIES),
        max_dt_s=d.max_dt_s,
        occlusion_tolerance_m=d.occlusion_tolerance_m,
        occlusion_block_px=d.occlusion_block_px,
        dbscan=OmegaConf.to_container(d.dbscan, resolve=True),
    )
    return {"labels": f"{Path(d.session) / 'labels'} ({n} scans)"}


def _campus_frames(cfg: DictConfig) -> dict[str, str]:
    """``data=campus_frames``: a campus session's images as a play frame dataset."""
    from navlab.campus.frames import write_campus_frames

    d = cfg.data
    out = write_campus_frames(
        d.session,
        Path(d.root) / d.name,
        size=d.size,
        shard_size=d.shard_size,
        overwrite=d.overwrite,
    )
    return {d.name: str(out)}


def _campus_align(cfg: DictConfig) -> dict[str, str]:
    """``data=campus_align``: COLMAP cameras aligned to the session's LiDAR poses (Kabsch)."""
    from navlab.campus.align import align_session

    d = cfg.data
    result = align_session(d.session, d.colmap, scale=d.scale, max_dt_s=d.max_dt_s)
    log.info(
        "%d pairs, rms %.4g m, rotation rms %.3g deg, scale %.6g; %d COLMAP names not in the "
        "session, %d images without a LiDAR pose",
        result.pairs,
        result.rms,
        result.rotation_rms_deg,
        result.fit.s,
        result.unmatched,
        result.no_pose,
    )
    return {"campus_alignment": str(result.path)}


def _beogym_sectors(cfg: DictConfig) -> dict[str, str]:
    """``data=beogym_sectors``: a splat.ply per sector of a session, listed in its graph."""
    from navlab.campus.sectors import SEQUENCE_GRAPH
    from navlab.envs.beogym.build import build_splat_sectors

    d = cfg.data
    made = build_splat_sectors(
        d.session,
        max_gaussians=d.max_gaussians,
        voxel_m=d.voxel_m,
        colour_views=d.colour_views,
        opacity=d.opacity,
        sh_degree=d.sh_degree,
        background=list(d.background),
        refine=OmegaConf.to_container(d.refine, resolve=True),
        seed=cfg.seed,
    )
    for m in made:
        refined = "" if m.loss_before is None else f", L1 {m.loss_before:.4f} -> {m.loss_after:.4f}"
        log.info(
            "sector %d: %d Gaussians (voxel %.3g m) from %d of %d points%s, %.1f s",
            m.index,
            m.num_gaussians,
            m.voxel_m,
            m.coloured,
            m.num_points,
            refined,
            m.seconds,
        )
    return {"sequence_graph": str(Path(d.session) / SEQUENCE_GRAPH)}


# data=<option> -> builder returning {dataset name: path}.
DATA_BUILDERS: dict[str, Callable[[DictConfig], dict[str, str]]] = {
    "atari_play": _atari_play,
    "dqn_replay": _dqn_replay,
    "streetlearn_play": _streetlearn_play,
    "synthetic_city": _synthetic_city,
    "streetlearn_convert": _streetlearn_convert,
    "fpv_bev": _fpv_bev,
    "carla_fpv_bev": _carla_fpv_bev,
    "fpv_bev_shifted": _fpv_bev_shifted,
    "embedded_sequences": _embedded_sequences,
    "campus_synthetic": _campus_synthetic,
    "campus_ingest": _campus_ingest,
    "campus_sectors": _campus_sectors,
    "campus_labels": _campus_labels,
    "campus_frames": _campus_frames,
    "campus_align": _campus_align,
    "beogym_sectors": _beogym_sectors,
}


@hydra.main(version_base="1.3", config_path=CONF, config_name="data")
@_reports_errors
def data(cfg: DictConfig) -> None:
    """``navlab-data``: build the dataset that ``data=`` names (``DATA_BUILDERS``)."""
    from hydra.core.hydra_config import HydraConfig

    from navlab.tracking import write_run_manifest
    from navlab.tracking.runs import AUTO, finished_run

    choice = HydraConfig.get().runtime.choices.get("data")
    if choice not in DATA_BUILDERS:
        raise ValueError(f"data={choice}: expected one of {sorted(DATA_BUILDERS)}")
    if cfg.resume not in (None, AUTO):
        raise ValueError(f"resume={cfg.resume}: navlab-data takes null or {AUTO}")
    d = cfg.data
    # The datamodule node belongs to navlab-pretrain (it names the objective's sampler).
    recording = {
        k: OmegaConf.to_container(v, resolve=True) if OmegaConf.is_config(v) else v
        for k, v in ((k, d[k]) for k in d if k != "datamodule")
    }
    config = {"seed": cfg.seed, "data": recording}
    run_dir = Path(cfg.paths.output_dir)
    done = finished_run(run_dir, config) if cfg.resume == AUTO else None
    # Skipped only while every dataset it made is still on disk.
    if done is not None and all(Path(p).exists() for p in done["outputs"].values()):
        log.info("%s: finished with these settings; nothing to do", run_dir)
        print(f"finished already: {run_dir}")
        return
    _setup(cfg.threads)
    made = DATA_BUILDERS[choice](cfg)
    for name, out in made.items():
        log.info("%s: %s", name, out)
    write_run_manifest(run_dir, task="data", outputs=made, config=config)
    print(f"datasets: {', '.join(made.values())}")


def _rl_env(
    game: str,
    *,
    num_envs: int,
    seed: int,
    artifact: str | None,
    embedding_stack: int,
    encoder_device: str,
    extra_keys: tuple[str, ...] = (),
    robustness: dict | None = None,
    **env_kw,
) -> EnvBase:
    """One ``navlab-rl`` env: the game's batched env, ending in the ``FrozenEncoder`` of
    ``artifact`` (None: the pixel stacks an end-to-end trunk reads).

    Module-level, so that a ``functools.partial`` over it pickles into collector workers.

    Args:
        game: the ``env.game``.
        num_envs: envs stepped together.
        seed: seeds them.
        artifact: an encoder artifact's path, or None.
        embedding_stack: embeddings the transform stacks.
        encoder_device: where the frozen encoder runs.
        extra_keys: observation vectors the frozen encoder appends to its embeddings.
        robustness: ``make_robustness`` arguments (ASC/TSC after the frozen encoder), or None.
        **env_kw: the other ``make_env`` arguments.
    """
    from navlab.rl import FrozenEncoder, make_env
    from navlab.rl.robustness import make_robustness

    base = make_env(game, num_envs=num_envs, seed=seed, **env_kw)
    if artifact is None:
        return base
    try:
        # Checks the artifact's input shape against the env's pixels before anything trains.
        encoder = FrozenEncoder(
            artifact, num_stack=embedding_stack, extra_keys=extra_keys, device=encoder_device
        )
        env = base.append_transform(encoder)
        checks = make_robustness(**robustness) if robustness else None
        return env if checks is None else env.append_transform(checks)
    except BaseException:
        base.close()
        raise


def _finish_loggers(loggers: list, status: str) -> None:
    """Finalizes the dashboards' loggers with ``status`` (``success`` or ``failed``); a W&B run
    is finished too (Lightning leaves it open), so its record is complete when navlab-rl ends.
    """
    from lightning.pytorch.loggers import WandbLogger

    for logger in loggers:
        logger.finalize(status)
        if isinstance(logger, WandbLogger):
            logger.experiment.finish(exit_code=0 if status == "success" else 1)


def _rl_loggers(cfg: DictConfig, config: dict, resumed_frames: int | None) -> list:
    """The dashboards' Lightning loggers of ``cfg.logger`` (conf/logger/), hyperparameters logged.

    The ``csv`` node is left out: navlab-rl writes its own metrics.csv (``train_ppo``). A
    resumed run logs again the steps after its checkpoint that the interrupted run had logged:
    TensorBoard (the same run directory) hides the interrupted run's ones (``purge_step``); W&B
    continues the interrupted run, dropping the steps it has already.

    Args:
        cfg: navlab-rl's config.
        config: ``cfg`` resolved, the hyperparameters the dashboards show.
        resumed_frames: the frames of the checkpoint a resumed run continues from; None: a new
            run.

    Returns:
        The loggers ``train_ppo`` sends each metrics.csv row to.
    """
    from hydra.utils import instantiate

    resumed = {
        "tensorboard": {} if resumed_frames is None else {"purge_step": resumed_frames + 1},
        "wandb": {"resume": resumed_frames is not None},
    }
    loggers = [
        instantiate(node, **resumed.get(key, {}))
        for key, node in cfg.logger.items()
        if key != "csv"
    ]
    for logger in loggers:
        logger.log_hyperparams(config)
    return loggers


@hydra.main(version_base="1.3", config_path=CONF, config_name="rl")
@_reports_errors
def rl(cfg: DictConfig) -> None:
    """``navlab-rl``: PPO on a frozen encoder's embeddings (``encoder=frozen``) or end to end
    (``encoder=e2e``), with periodic evaluation; ``resume=`` continues a killed run."""
    from hydra.core.hydra_config import HydraConfig

    # The encoder= choice names no file (conf/rl.yaml), so only Hydra's record of it says which.
    mode = HydraConfig.get().runtime.choices.get("encoder")
    if mode not in ("frozen", "e2e"):
        raise ValueError(
            f"encoder={mode}: navlab-rl takes encoder=frozen (with encoder.artifact=...) or "
            "encoder=e2e (its architecture: encoder@encoder.arch=<conf/encoder option>)"
        )
    import torch

    from navlab.rl import StackedEncoder
    from navlab.rl.ppo import LAST_CHECKPOINT, ppo_config, train_ppo
    from navlab.storage.atomic import sha256_file
    from navlab.tracking import write_run_manifest
    from navlab.tracking.runs import config_changes

    _setup(cfg.threads)
    # TorchRL logs each storage allocation at INFO, in colour, between the progress lines.
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    OmegaConf.update(cfg, "encoder.mode", mode, force_add=True)
    if (placed := _run_dir(cfg, LAST_CHECKPOINT)) is None:
        return
    run_dir, resume = placed
    config = OmegaConf.to_container(cfg, resolve=True)
    if resume:
        saved = run_dir / "config.yaml"
        changes = config_changes(OmegaConf.to_container(OmegaConf.load(saved)), config)
        if changes:
            raise ValueError(
                f"resume: this command's settings differ from the run's ({saved}): "
                f"{'; '.join(changes)}; repeat the run's settings"
            )
    artifact = None
    if mode == "frozen":
        if OmegaConf.is_missing(cfg.encoder, "artifact"):
            raise ValueError("encoder.artifact: required, e.g. encoder.artifact=path/to/encoder.pt")
        artifact = Path(cfg.encoder.artifact)
        if not artifact.is_file():
            raise FileNotFoundError(f"encoder.artifact: no encoder artifact at {artifact}")
    elif not OmegaConf.is_missing(cfg.encoder, "artifact"):
        raise ValueError("encoder.artifact: encoder=e2e trains encoder.arch from scratch; drop it")
    elif cfg.encoder.device != "cpu":
        raise ValueError(f"encoder.device: encoder=e2e trains on the cpu, got {cfg.encoder.device}")
    ppo = ppo_config(OmegaConf.to_container(cfg.ppo, resolve=True))
    r = cfg.robustness
    if r.mode != "none" and mode == "e2e":
        raise ValueError(f"robustness={r.mode}: ASC/TSC check a frozen encoder's embeddings")
    robustness = {
        "mode": r.mode,
        # A path left ??? reaches make_robustness as None, whose error names the key.
        "anchors_path": None if OmegaConf.is_missing(r, "anchors") else r.anchors,
        "memory_path": None if OmegaConf.is_missing(r, "memory") else r.memory,
        "rho": r.rho,
        "confidence": r.confidence,
        "metric": r.metric,
        "frame_key": r.frame_key,
    }
    torch.manual_seed(cfg.seed)
    e = cfg.env
    trunk = None
    extra_keys = tuple(e.extra_keys)
    if mode == "e2e":
        arch = OmegaConf.to_container(cfg.encoder.arch, resolve=True)
        trunk = StackedEncoder(
            arch,
            num_stack=e.embedding_stack,
            channels_per_frame=e.channels // e.frame_stack,
            extra_keys=extra_keys,
        )

    build = functools.partial(
        _rl_env,
        e.game,
        artifact=None if artifact is None else str(artifact),
        embedding_stack=e.embedding_stack,
        encoder_device=cfg.encoder.device,
        extra_keys=extra_keys,
        robustness=robustness,
        frame_stack=e.frame_stack if trunk is None else trunk.frames_needed,
        episodic_life=e.episodic_life,
        reward_clipping=e.reward_clipping,
        **OmegaConf.to_container(e.kwargs, resolve=True),
    )
    worker_env = None
    if ppo.collector != "single":
        # train_ppo checks that the workers divide env.num_envs; it seeds each worker's games.
        per_worker = e.num_envs // ppo.collector_workers
        worker_env = functools.partial(build, num_envs=per_worker, seed=cfg.seed)
    env = build(num_envs=e.num_envs, seed=cfg.seed)
    eval_env = None
    try:
        if ppo.eval_every:
            eval_env = build(num_envs=e.num_envs, seed=cfg.seed)  # reseeded per evaluation
        if not resume:
            OmegaConf.save(cfg, run_dir / "config.yaml", resolve=True)
        resumed_frames = None
        if resume:
            resumed_frames = torch.load(run_dir / LAST_CHECKPOINT, weights_only=True)["frames"]
        loggers = _rl_loggers(cfg, config, resumed_frames)
        status = "failed"
        try:
            summary = train_ppo(
                env,
                ppo,
                run_dir,
                trunk=trunk,
                head_hidden=e.head_hidden,
                eval_env=eval_env,
                worker_env=worker_env,
                seed=cfg.seed,
                resume=resume,
                loggers=loggers,
            )
            status = "success"
        finally:
            _finish_loggers(loggers, status)
    finally:
        env.close(raise_if_closed=False)
        if eval_env is not None:
            eval_env.close(raise_if_closed=False)
    write_run_manifest(
        run_dir,
        task="rl",
        config=config,
        inputs={} if artifact is None else {"encoder": sha256_file(artifact)},
        outputs=summary,
    )
    print(
        f"trained {summary['frames']} frames in {summary['wall_s']:.1f} s "
        f"({summary['steps_per_s']:.0f} steps/s)"
    )
    if ppo.eval_every:
        print(f"evaluation: mean return {summary['eval/episode_reward']} (last, deterministic)")
    print(f"metrics:    {summary['metrics']}")
    print(f"checkpoint: {summary['checkpoint']}")


@hydra.main(version_base="1.3", config_path=CONF, config_name="plan")
@_reports_errors
def plan(cfg: DictConfig) -> None:
    """``navlab-plan``: A* over the reconstructed (or true) BEV in navlab/PointNav-v0; reports
    the success rate and writes ``metrics.json``."""
    from navlab.encoders import load_encoder
    from navlab.envs.pointnav.env import PointNavEnv
    from navlab.envs.pointnav.navigate import (
        PlannerSettings,
        ReconstructedBEV,
        ground_truth_bev,
        navigate,
    )
    from navlab.storage import atomic_write_json
    from navlab.storage.atomic import sha256_file
    from navlab.tracking import write_run_manifest

    _setup(cfg.threads)
    p = OmegaConf.to_container(cfg.planner, resolve=True)
    threshold = p.pop("threshold")
    kwargs = OmegaConf.to_container(cfg.env.kwargs, resolve=True)
    env = PointNavEnv(**kwargs)
    settings = PlannerSettings(**p)
    inputs = {}
    if cfg.bev == "ground_truth":
        source = ground_truth_bev
    elif cfg.bev == "reconstruction":
        if OmegaConf.is_missing(cfg.encoder, "artifact"):
            raise ValueError("encoder.artifact: required for bev=reconstruction")
        artifact = Path(cfg.encoder.artifact)
        decoder = Path(cfg.encoder.decoder or artifact.parent / "decoder.pt")
        for key, path in (("encoder.artifact", artifact), ("encoder.decoder", decoder)):
            if not path.is_file():
                raise FileNotFoundError(f"{key}: no file at {path}")
        source = ReconstructedBEV(load_encoder(artifact), load_encoder(decoder), threshold)
        inputs = {"encoder": sha256_file(artifact), "decoder": sha256_file(decoder)}
    else:
        raise ValueError(f"bev: expected reconstruction or ground_truth, got {cfg.bev!r}")
    result = navigate(env, source, episodes=cfg.episodes, seed=cfg.seed, settings=settings)
    run_dir = Path(cfg.paths.output_dir)
    atomic_write_json(run_dir / "metrics.json", result)
    summary = {k: v for k, v in result.items() if k != "episodes"}
    write_run_manifest(
        run_dir,
        task="plan",
        config=OmegaConf.to_container(cfg, resolve=True),
        inputs=inputs,
        outputs=summary,
    )
    print(
        f"planning ({cfg.bev} BEV, {cfg.episodes} episodes): success rate "
        f"{summary['success_rate']:.2f}, collisions {summary['collision_rate']:.2f}, "
        f"route reached {summary['mean_reward']:.2f}, {summary['plan_ms']:.1f} ms per step"
    )
    print(f"metrics: {run_dir / 'metrics.json'}")


@hydra.main(version_base="1.3", config_path=CONF, config_name="eval")
@_reports_errors
def evaluate(cfg: DictConfig) -> None:
    """``navlab-eval``: the BEV world model's evaluation tables (thesis Figs. 2.5 and 2.6) for a
    navlab-pretrain run, on any recorded split."""
    from navlab.encoders import load_encoder
    from navlab.probes.bev_eval import (
        bev_table,
        evaluate_bev,
        evaluate_sequences,
        sequence_table,
        write_report,
    )
    from navlab.rl.robustness import load_anchors
    from navlab.storage import FrameDataset
    from navlab.tracking import write_run_manifest

    _setup(cfg.threads)
    if OmegaConf.is_missing(cfg, "run"):
        raise ValueError(
            "run: required, a navlab-pretrain run directory (run=outputs/pretrain/...)"
        )
    run = Path(cfg.run)
    if not (run / "encoder.pt").is_file():
        raise FileNotFoundError(f"run: no encoder.pt in {run}")

    def optional(name: str):
        return load_encoder(run / name) if (run / name).is_file() else None

    encoder, decoder = load_encoder(run / "encoder.pt"), optional("decoder.pt")
    anchors = load_anchors(run / "anchors.pt") if (run / "anchors.pt").is_file() else None
    root = Path(cfg.root)
    train, test = FrameDataset(root / cfg.train_split), FrameDataset(root / cfg.split)
    title = f"{run.name} on {cfg.split} ({root})"
    if cfg.table == "classes":
        if anchors is None:
            raise FileNotFoundError(f"run: no anchors.pt in {run} (navlab-pretrain writes it)")
        result = evaluate_bev(
            encoder,
            train,
            test,
            anchors,
            decoder=decoder,
            classifier=optional("classifier.pt"),
            max_frames=cfg.max_frames,
            seed=cfg.seed,
        )
        table = bev_table(result, title=title)
    elif cfg.table == "sequences":
        if decoder is None:
            raise FileNotFoundError(
                f"run: no decoder.pt in {run}; fit one with objective=bev_decoder encoder=artifact"
            )
        q = cfg.sequences
        memory = None
        if q.memory is not None:
            if not Path(q.memory).is_file():
                raise FileNotFoundError(f"sequences.memory: no file at {q.memory}")
            memory = load_encoder(q.memory)
        result = evaluate_sequences(
            encoder,
            decoder,
            train,
            test,
            asc=anchors,
            memory=memory,
            rho=q.rho,
            confidence=q.confidence,
            episodes=q.episodes,
            min_frames=q.min_frames,
            corrupt=q.corrupt,
            max_frames=cfg.max_frames,
            seed=cfg.seed,
        )
        table = sequence_table(result, title=title)
    else:
        raise ValueError(f"table: expected classes or sequences, got {cfg.table!r}")
    out = Path(cfg.paths.output_dir)
    report = write_report(out / f"{cfg.table}_{cfg.split}", result, table)
    write_run_manifest(
        out,
        task="eval",
        config=OmegaConf.to_container(cfg, resolve=True),
        inputs={"train": train.content_hash, "test": test.content_hash},
        outputs={"report": str(report)},
    )
    print(table)
    print(f"report: {report}")


@hydra.main(version_base="1.3", config_path=CONF, config_name="figure")
@_reports_errors
def figure(cfg: DictConfig) -> None:
    """``navlab-figure``: aggregate finished runs into a report (figures, tables, report.md)."""
    from hydra.utils import instantiate

    if OmegaConf.is_missing(cfg, "runs"):
        raise ValueError("runs: required, the directory holding the runs, e.g. runs=outputs/...")
    report = instantiate(cfg.figure)(cfg.runs, out=cfg.out)
    print(f"report: {report}")


@hydra.main(version_base="1.3", config_path=CONF, config_name="quickstart")
@_reports_errors
def quickstart(cfg: DictConfig) -> None:
    """``navlab-quickstart`` (``make demo``): play data -> encoders -> PPO -> report."""
    from navlab.quickstart import run_stages

    report = run_stages(cfg)
    print(report.read_text())
