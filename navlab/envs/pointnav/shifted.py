"""A "street-view-like" shifted evaluation set (the thesis's Fig. 2.5 lower table).

The thesis validates its perception model on Google Street View crops of the USC campus: 90
degree views from a car-roof camera, other cameras and textures than the simulator's, sorted
into the six road-layout classes with a broad, even class distribution and no temporal order.
navlab builds the same kind of set from a recorded split (normally a held-out town): a
class-balanced, shuffled draw of its rows, each re-rendered at the row's pose from a camera
``camera_height_m`` up (Street View: about 2.5 m) under another seeded lighting and palette,
then blurred and JPEG-compressed like a photograph. The BEV, pose and class of each row are the
source's, so the labels stay exact. Every row is its own one-frame episode.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

import navlab
from navlab.envs.atari.resume import resume_point
from navlab.envs.pointnav.dataset import _columns
from navlab.envs.pointnav.render import render_fpv
from navlab.envs.pointnav.town import Town, _weather, make_town
from navlab.storage import FrameDataset, ShardWriter

RESUME_KEYS = ("source", "shift", "seed")


def _draw_rows(labels: np.ndarray, per_class: int, rng: np.random.Generator) -> np.ndarray:
    """Up to ``per_class`` rows of each class present, all shuffled together."""
    picked = [
        rng.choice(
            np.flatnonzero(labels == c),
            size=min(per_class, int(np.sum(labels == c))),
            replace=False,
        )
        for c in np.unique(labels)
    ]
    return rng.permutation(np.concatenate(picked))


def photograph(image: np.ndarray, *, blur_sigma: float, jpeg_quality: int) -> np.ndarray:
    """A rendered (H, W, 3) uint8 view through a camera's blur and a JPEG round trip."""
    out = image
    if blur_sigma > 0:
        out = cv2.GaussianBlur(out, (0, 0), blur_sigma)
    if jpeg_quality < 100:
        ok, data = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        if not ok:
            raise RuntimeError("photograph: cv2.imencode failed")
        out = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    return out


def write_shifted(
    source: str | Path,
    dest: str | Path,
    *,
    per_class: int = 200,
    camera_height_m: float = 2.5,
    fov_deg: float = 90.0,
    blur_sigma: float = 0.8,
    jpeg_quality: int = 50,
    seed: int = 0,
    shard_size: int = 10_000,
    progress: bool = True,
) -> Path:
    """Writes the shifted set of the FPV/BEV dataset ``source`` into ``dest``.

    Args:
        source: a dataset written by ``record_fpv_bev`` (its manifest names the towns).
        dest: the new dataset's directory; an unfinished one with the same settings resumes.
        per_class: rows drawn per road class (fewer when the source has fewer).
        camera_height_m: the camera's height above the ground.
        fov_deg: horizontal field of view.
        blur_sigma: Gaussian blur in pixels (0: none).
        jpeg_quality: JPEG quality in [1, 100] (100: no compression).
        seed: fixes the rows drawn and the new lighting of every town.
        shard_size: frames per shard.
        progress: show a progress bar.

    Returns:
        ``dest`` as a Path.
    """
    if per_class < 1:
        raise ValueError(f"per_class: expected >= 1, got {per_class}")
    if not 1 <= jpeg_quality <= 100:
        raise ValueError(f"jpeg_quality: expected 1..100, got {jpeg_quality}")
    if not camera_height_m > 0 or blur_sigma < 0:
        raise ValueError(
            f"camera_height_m must be > 0 and blur_sigma >= 0, got {camera_height_m}, {blur_sigma}"
        )
    src = FrameDataset(source)
    recorded = src.manifest["meta"]
    if "towns" not in recorded or "views" not in recorded:
        raise ValueError(f"{src.root}: not an fpv_bev recording (its manifest has no towns/views)")
    views = recorded["views"]
    shift = {
        "per_class": per_class,
        "camera_height_m": camera_height_m,
        "fov_deg": fov_deg,
        "blur_sigma": blur_sigma,
        "jpeg_quality": jpeg_quality,
    }
    meta: dict[str, Any] = json.loads(
        json.dumps(
            {
                "source": {"root": str(src.root), "content_hash": src.content_hash},
                "shift": shift,
                "seed": seed,
                "towns": recorded["towns"],
                "views": views,
                "rows": "one-frame episodes: the source's rows, class-balanced and shuffled, "
                "re-rendered from a street-view-like camera",
                "versions": {"navlab": navlab.__version__},
            }
        )
    )
    dest = Path(dest)
    _, start, _, _ = resume_point(dest, meta, RESUME_KEYS, "written")
    rng = np.random.default_rng([seed, 0x5111F7])
    rows = _draw_rows(src.column("road_class"), per_class, rng)
    town_seeds = sorted({int(t) for t in src.column("town")})
    kwargs = recorded["towns"]["kwargs"]
    # Another lighting and palette per town, the same for every row of it.
    towns: dict[int, Town] = {
        t: dataclasses.replace(make_town(t, **kwargs), weather=_weather(rng)) for t in town_seeds
    }
    size = int(views["fpv_size"])
    columns = {name: src.column(name) for name in _columns(int(views["bev_size"]))}
    with ShardWriter(
        dest,
        frame_shape=(3, size, size),
        columns=_columns(int(views["bev_size"])),
        shard_size=shard_size,
        meta=meta,
    ) as writer:
        for i in tqdm(range(start, len(rows)), desc="shifted", unit="frame", disable=not progress):
            r = int(rows[i])
            pose = tuple(float(v) for v in columns["pose"][r])
            view = render_fpv(
                towns[int(columns["town"][r])],
                pose,
                width=size,
                height=size,
                fov_deg=fov_deg,
                camera_height_m=camera_height_m,
            )
            image = photograph(view, blur_sigma=blur_sigma, jpeg_quality=jpeg_quality)
            fields = {name: columns[name][r] for name in ("bev", "pose", "goal", "action")}
            writer.extend(
                image.transpose(2, 0, 1)[None],
                **{k: v[None] for k, v in fields.items()},
                road_class=columns["road_class"][r : r + 1],
                town=columns["town"][r : r + 1],
                expert=columns["expert"][r : r + 1],
                reward=np.float32(0.0),
                terminal=np.array([False]),
                truncated=np.array([True]),
                episode=np.int64(i),
                step=np.int32(0),
            )
    return dest
