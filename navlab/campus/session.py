"""Whole-session steps of the campus pipeline, over an ingested session directory.

:func:`build_sectors` cuts the session into sectors with their merged clouds, occupancy and
elevation maps and writes the sequence graph (what BeoGym reads); :func:`label_scans` labels
every scan's points from the images nearest it (a labeller's masks projected with eq. 4.1,
majority vote, DBSCAN clean-up) and writes one ``labels/<stamp>.json`` per scan. Both read the
camera offsets of ``sync.json`` (:func:`navlab.campus.sync.estimate_offsets`).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from navlab.campus.labeller import Labeller
from navlab.campus.maps import write_sector_maps
from navlab.campus.poses import camera_poses, interpolate_poses
from navlab.campus.projection import assign_labels, clean_labels, labels_path, write_labels_json
from navlab.campus.sectors import SEQUENCE_GRAPH, Sector, make_sectors, write_sequence_graph
from navlab.campus.sync import apply_offset, load_offsets, session_images


def _read_json(path: Path) -> Any:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: missing (run navlab-data data=campus_ingest first)")
    return json.loads(path.read_text())


def _complete(session: Path) -> None:
    manifest = _read_json(session / "manifest.json")
    if not manifest.get("complete"):
        raise ValueError(f"{session / 'manifest.json'}: the session's ingest did not finish")


def scans(session: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """The session's scan stamps (S,) int64, ascending, and their LiDAR poses (S, 4, 4)."""
    session = Path(session)
    stamps = np.array(sorted(int(p.stem) for p in (session / "scans").glob("*.npy")), np.int64)
    if len(stamps) == 0:
        raise ValueError(f"{session / 'scans'}: no scans")
    poses = np.load(session / "poses.npz")
    return stamps, interpolate_poses(stamps, poses["t_ns"], poses["T"], clamp=True)


def image_stamps(session: str | Path) -> dict[int, np.ndarray]:
    """Each camera's image stamps (ascending, int64) on the LiDAR clock (``sync.json`` applied)."""
    session = Path(session)
    offsets = load_offsets(session)
    out = {}
    for cam, images in session_images(session).items():
        if cam not in offsets:
            raise ValueError(f"{session / 'sync.json'}: no offset for camera {cam}")
        out[cam] = apply_offset(np.array([t for t, _ in images], np.int64), offsets[cam])
    return out


def build_sectors(
    session: str | Path, *, images_per_sector: int = 1250, maps: Mapping[str, Any] | None = None
) -> list[Sector]:
    """Cuts the session into sectors, writes their clouds and maps, and the sequence graph.

    Args:
        session: an ingested session with ``sync.json``.
        images_per_sector: images (all cameras together) per sector; the thesis: 1250.
        maps: :func:`navlab.campus.maps.occupancy_and_elevation` arguments.

    Returns:
        The sectors, with their files.
    """
    session = Path(session)
    _complete(session)
    stamps, poses = scans(session)
    images = np.sort(np.concatenate(list(image_stamps(session).values())))
    sectors = make_sectors(images, stamps, poses, images_per_sector=images_per_sector)
    sectors = [
        dataclasses.replace(s, files=write_sector_maps(session, s, stamps, poses, **(maps or {})))
        for s in tqdm(sectors, desc="sectors", unit="sector")
    ]
    write_sequence_graph(session / SEQUENCE_GRAPH, sectors)
    return sectors


def label_scans(
    session: str | Path,
    labeller: Labeller,
    categories: Mapping[str, str],
    *,
    max_dt_s: float = 0.05,
    occlusion_tolerance_m: float | None = None,
    occlusion_block_px: int = 4,
    dbscan: Mapping[str, Any] | None = None,
) -> int:
    """Labels every scan from each camera's image nearest it in time, and writes labels.json.

    Args:
        session: an ingested session with ``sync.json``.
        labeller: maps an RGB image to a label mask over its ``vocabulary``.
        categories: label name -> category (thesis table 4.3) for every vocabulary name.
        max_dt_s: a camera votes on a scan only with an image this close to it in time.
        occlusion_tolerance_m: :func:`~navlab.campus.projection.assign_labels`'s z-buffer test.
        occlusion_block_px: its pixel blocks.
        dbscan: :func:`~navlab.campus.projection.clean_labels` arguments.

    Returns:
        The number of scans labelled.
    """
    session = Path(session)
    _complete(session)
    info = _read_json(session / "camera_info.json")
    extrinsics = _read_json(session / "extrinsics.json")
    offsets = load_offsets(session)
    pose_file = np.load(session / "poses.npz")
    stamps, scan_poses = scans(session)
    files = session_images(session)
    synced = image_stamps(session)
    for cam in files:
        for key, table in (("camera_info.json", info), ("extrinsics.json", extrinsics)):
            if str(cam) not in table:
                raise ValueError(f"{session / key}: no entry for camera {cam}")
    vocabulary = list(labeller.vocabulary)
    for t, T_world_lidar in tqdm(
        zip(stamps, scan_poses, strict=True), total=len(stamps), desc="labels", unit="scan"
    ):
        points = np.load(session / "scans" / f"{t}.npy")[:, :3].astype(np.float64)
        world = points @ T_world_lidar[:3, :3].T + T_world_lidar[:3, 3]
        views = []
        for cam, images in files.items():
            i = int(np.argmin(np.abs(synced[cam] - t)))
            if abs(int(synced[cam][i]) - int(t)) > max_dt_s * 1e9:
                continue
            stamp, path = images[i]
            rgb = cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            mask = labeller.label(rgb, camera_id=cam, stamp_ns=stamp)
            T_world_cam = camera_poses(
                np.array([stamp]),
                offsets[cam],
                pose_file["t_ns"],
                pose_file["T"],
                np.asarray(extrinsics[str(cam)], np.float64),
                clamp=True,
            )[0]
            views.append((mask, np.asarray(info[str(cam)]["K"], np.float64), T_world_cam))
        labels = assign_labels(
            world,
            views,
            vocabulary=vocabulary,
            occlusion_tolerance_m=occlusion_tolerance_m,
            occlusion_block_px=occlusion_block_px,
        )
        labels = clean_labels(world, labels, **(dbscan or {}))
        write_labels_json(labels_path(session, int(t)), labels, vocabulary, categories)
    return len(stamps)
