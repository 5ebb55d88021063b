"""Splat sectors from a campus session (``navlab-data data=beogym_sectors``, thesis 5.2.2).

For each node of ``<session>/sequence_graph.json`` (made by ``navlab-data data=campus_sectors``):

1. **Colour the cloud.** The sector's merged cloud (``cloud.npy``, sector frame, its scans'
   points in scan order) is cut back into scans; each scan's points are projected (eq. 4.1,
   :func:`navlab.campus.projection.project`) into the ``colour_views`` images of every camera
   nearest the scan in time, and a point takes the median colour of the views that see it. The
   LiDAR and the cameras stand close together and look at the same moment, so no occlusion test
   is run. Points that no image sees are dropped.
2. **Downsample.** Points are averaged (position and colour) per voxel; the voxel side starts at
   ``voxel_m`` and grows until at most ``max_gaussians`` voxels remain.
3. **Initialise** as 3D Gaussian Splatting does: isotropic scales, the mean distance to the three
   nearest neighbours; identity rotations; one ``opacity``; SH DC ``(rgb - 0.5) / C0`` with zero
   higher bands up to ``sh_degree``. Opacity 0.5 rather than 3DGS's 0.1, since an unrefined
   sector must already look like its images, and neighbouring Gaussians overlap.
4. **Refine** (optional, ``refine.steps``): Adam on the raw parameters (means, log scales,
   quaternions, opacity logits, SH) against the sector's posed images, one random image per step,
   downscaled ``refine.downscale`` times, photometric L1, rendered by ``render_torch_params``
   (``refine.backend=torch``, CPU or GPU) or gsplat (``refine.backend=gsplat``, CUDA).
5. **Write** ``sectors/<i:04d>/splat.ply`` (INRIA layout, sector frame) and add ``"splat"`` to
   the node's ``files`` in the sequence graph.

Camera poses: ``T_world_lidar(stamp + offset) @ T_lidar_cam`` at each image
(:func:`navlab.campus.poses.camera_poses`), moved into the sector frame. Campus intrinsics put
pixel centres at integer coordinates (OpenCV); the renderers put them at +0.5, so the principal
point moves half a pixel when a campus camera renders (:func:`render_intrinsics`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from scipy.spatial import cKDTree
from tqdm import tqdm

from navlab.campus.poses import camera_poses
from navlab.campus.projection import pixel_of, project
from navlab.campus.sectors import (
    SEQUENCE_GRAPH,
    Sector,
    read_sequence_graph,
    relative_transform,
    sector_dir,
    write_sequence_graph,
)
from navlab.campus.session import _complete, _read_json, image_stamps
from navlab.campus.sync import load_offsets, session_images
from navlab.envs.beogym.gaussians import Gaussians, save_ply
from navlab.envs.beogym.render import SH_C0
from navlab.envs.beogym.render_torch import gaussians_to_torch, render_torch_params

SPLAT_NAME = "splat.ply"
# Adam step sizes per parameter group, 3DGS's (means in metres, the rest on raw parameters).
DEFAULT_LR = {"means": 1.6e-4, "scales": 5e-3, "quats": 1e-3, "opacities": 5e-2, "sh": 2.5e-3}


@dataclass(frozen=True)
class View:
    """One posed image of a sector.

    Attributes:
        path: the JPEG.
        camera: camera id.
        stamp_ns: its stamp on the LiDAR clock.
        K: (3, 3) campus intrinsics (OpenCV pixel centres).
        width: image width.
        height: image height.
        T_sector_cam: (4, 4) camera pose in the sector frame (OpenCV camera axes).
    """

    path: Path
    camera: int
    stamp_ns: int
    K: np.ndarray
    width: int
    height: int
    T_sector_cam: np.ndarray

    def viewmat(self) -> np.ndarray:
        """(4, 4) sector-to-camera matrix, the renderers' ``viewmat``."""
        return relative_transform(self.T_sector_cam, np.eye(4))

    def rgb(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB."""
        image = cv2.imread(str(self.path), cv2.IMREAD_COLOR)
        if image is None:
            raise ValueError(f"{self.path}: cannot decode the image")
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


@dataclass(frozen=True)
class Refine:
    """Photometric refinement settings (module docstring, step 4).

    Attributes:
        steps: Adam steps; 0 writes the initialisation.
        device: torch device.
        backend: ``torch`` (:func:`render_torch_params`) or ``gsplat`` (CUDA).
        downscale: images are shrunk this many times (cv2.INTER_AREA) before fitting.
        lr: step size per group: means, scales, quats, opacities, sh (higher bands: sh / 20).
        eval_images: images, evenly spaced, on which the loss before and after is measured.
    """

    steps: int = 0
    device: str = "cpu"
    backend: str = "torch"
    downscale: int = 4
    lr: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_LR))
    eval_images: int = 8


@dataclass(frozen=True)
class SplatSector:
    """What :func:`build_splat_sectors` made of one sector.

    Attributes:
        index: the sector id.
        path: the splat file.
        num_points: points of its cloud; coloured: those some image saw.
        num_gaussians: Gaussians written; voxel_m: the voxel side that left them.
        loss_before, loss_after: mean L1 over the evaluation images around refinement (None
            without refinement).
        seconds: wall time of the sector.
    """

    index: int
    path: Path
    num_points: int
    coloured: int
    num_gaussians: int
    voxel_m: float
    loss_before: float | None
    loss_after: float | None
    seconds: float


def render_intrinsics(K: np.ndarray, scale_x: float = 1.0, scale_y: float = 1.0) -> np.ndarray:
    """Campus ``K`` (pixel centres at integers) -> the renderers' (centres at +0.5), resized.

    Args:
        K: (3, 3) campus intrinsics.
        scale_x: new width / old width.
        scale_y: new height / old height.
    """
    out = np.asarray(K, dtype=np.float64).copy()
    out[0, 2] += 0.5
    out[1, 2] += 0.5
    return np.diag([scale_x, scale_y, 1.0]) @ out


def sector_views(session: str | Path, sector: Sector) -> list[View]:
    """The posed images of ``sector``: those whose synchronised stamps lie in its interval.

    Args:
        session: an ingested session with ``sync.json``.
        sector: a node of its sequence graph.

    Returns:
        The views, camera by camera, in time order.
    """
    session = Path(session)
    info = _read_json(session / "camera_info.json")
    extrinsics = _read_json(session / "extrinsics.json")
    offsets = load_offsets(session)
    pose_file = np.load(session / "poses.npz")
    synced = image_stamps(session)
    views = []
    for cam, files in session_images(session).items():
        for key, table in (("camera_info.json", info), ("extrinsics.json", extrinsics)):
            if str(cam) not in table:
                raise ValueError(f"{session / key}: no entry for camera {cam}")
        mine = np.flatnonzero(
            (synced[cam] >= sector.image_first_ns) & (synced[cam] <= sector.image_last_ns)
        )
        if len(mine) == 0:
            continue
        T_world_cam = camera_poses(
            np.array([files[i][0] for i in mine], np.int64),
            offsets[cam],
            pose_file["t_ns"],
            pose_file["T"],
            np.asarray(extrinsics[str(cam)], np.float64),
            clamp=True,
        )
        cam_info = info[str(cam)]
        views += [
            View(
                path=files[i][1],
                camera=cam,
                stamp_ns=int(synced[cam][i]),
                K=np.asarray(cam_info["K"], np.float64),
                width=int(cam_info["width"]),
                height=int(cam_info["height"]),
                T_sector_cam=relative_transform(sector.T_world_sector, T),
            )
            for i, T in zip(mine, T_world_cam, strict=True)
        ]
    return views


def _scan_rows(session: Path, sector: Sector, cloud_path: Path, n: int) -> np.ndarray:
    """(S + 1,) row offsets of each scan's points in the sector's merged cloud."""
    counts = [
        np.load(session / "scans" / f"{int(t)}.npy", mmap_mode="r").shape[0]
        for t in sector.scan_stamps_ns
    ]
    rows = np.concatenate([[0], np.cumsum(counts)])
    if rows[-1] != n:
        raise ValueError(
            f"{cloud_path}: {n} points but its scans hold {rows[-1]}; rebuild the sectors "
            "(navlab-data data=campus_sectors)"
        )
    return rows


def colour_points(
    points: np.ndarray,
    rows: np.ndarray,
    scan_stamps_ns: np.ndarray,
    views: Sequence[View],
    *,
    colour_views: int = 2,
) -> np.ndarray:
    """Colours each scan's points from every camera's images nearest the scan in time.

    Args:
        points: (N, 3) sector-frame points, scan after scan.
        rows: (S + 1,) row offsets of the scans in ``points``.
        scan_stamps_ns: (S,) the scans' stamps.
        views: the sector's posed images.
        colour_views: images per camera and scan, nearest in time first.

    Returns:
        (N, 3) float64 RGB in [0, 1], the median over the views that see a point; NaN where none.
    """
    by_camera: dict[int, list[View]] = {}
    for v in views:
        by_camera.setdefault(v.camera, []).append(v)
    cache: dict[Path, np.ndarray] = {}
    out = np.full((len(points), 3), np.nan)
    for s, t in enumerate(scan_stamps_ns):
        pts = points[rows[s] : rows[s + 1]]
        samples = np.full((len(by_camera) * colour_views, len(pts), 3), np.nan)
        used = []
        for cam_views in by_camera.values():
            dt = np.abs(np.array([v.stamp_ns for v in cam_views]) - int(t))
            used += [cam_views[i] for i in np.argsort(dt, kind="stable")[:colour_views]]
        for k, view in enumerate(used):
            if view.path not in cache:
                cache[view.path] = view.rgb()
            uv, _, visible = project(pts, view.K, view.T_sector_cam, view.width, view.height)
            col, row = pixel_of(uv[visible]).T
            samples[k, visible] = cache[view.path][row, col] / 255.0
        # Scans come in time order: the next one needs these images or later ones.
        cache = {v.path: cache[v.path] for v in used}
        seen = ~np.isnan(samples[..., 0]).all(axis=0)
        out[rows[s] : rows[s + 1]][seen] = np.nanmedian(samples[:, seen], axis=0)
    return out


def voxel_downsample(
    points: np.ndarray, colours: np.ndarray, *, voxel_m: float, max_points: int
) -> tuple[np.ndarray, np.ndarray, float]:
    """Averages points and colours per voxel, growing the voxel until few enough remain.

    Args:
        points: (N, 3).
        colours: (N, 3).
        voxel_m: the first voxel side.
        max_points: the most voxels to keep.

    Returns:
        (M, 3) mean points, (M, 3) mean colours, the voxel side used; M <= max_points.
    """
    if max_points < 1 or voxel_m <= 0:
        raise ValueError(f"max_gaussians, voxel_m: expected >= 1, > 0, got {max_points}, {voxel_m}")
    origin = points.min(axis=0)
    while True:
        cells = np.floor((points - origin) / voxel_m).astype(np.int64)
        # One integer per voxel: 1-D unique is far faster than unique rows.
        keys = np.ravel_multi_index(cells.T, tuple(cells.max(axis=0) + 1))
        _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
        if len(counts) <= max_points:
            break
        # Points lie on surfaces: the voxel count falls with the square of the side.
        voxel_m *= max(1.05, float(np.sqrt(len(counts) / max_points)))

    def mean(values: np.ndarray) -> np.ndarray:
        sums = np.stack([np.bincount(inverse, values[:, j], len(counts)) for j in range(3)], 1)
        return sums / counts[:, None]

    return mean(points), mean(colours), voxel_m


def init_gaussians(
    points: np.ndarray, colours: np.ndarray, *, opacity: float = 0.5, sh_degree: int = 0
) -> Gaussians:
    """3DGS-style Gaussians at ``points`` (module docstring, step 3).

    Args:
        points: (N, 3) positions.
        colours: (N, 3) RGB in [0, 1].
        opacity: every Gaussian's opacity, in (0, 1).
        sh_degree: 0..3; bands above 0 start at zero.
    """
    n = len(points)
    if not 0 < opacity < 1:
        raise ValueError(f"opacity: expected a value in (0, 1), got {opacity}")
    if n < 2:
        raise ValueError(f"init_gaussians: need at least 2 points, got {n}")
    k = min(4, n)
    dist, _ = cKDTree(points).query(points, k=k)
    scale = np.maximum(dist[:, 1:].mean(axis=1), 1e-3)  # column 0 is the point itself
    sh = np.zeros((n, (sh_degree + 1) ** 2, 3))
    sh[:, 0] = (colours - 0.5) / SH_C0
    return Gaussians(
        means=points,
        quats=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
        scales=np.repeat(scale[:, None], 3, axis=1),
        opacities=np.full(n, opacity),
        sh=sh,
        sh_degree=sh_degree,
    )


def _targets(views: Sequence[View], downscale: int) -> tuple[torch.Tensor, list[np.ndarray]]:
    """(V, h, w, 3) uint8 downscaled images and each one's render intrinsics."""
    images, Ks = [], []
    for v in views:
        w, h = max(1, v.width // downscale), max(1, v.height // downscale)
        images.append(cv2.resize(v.rgb(), (w, h), interpolation=cv2.INTER_AREA))
        Ks.append(render_intrinsics(v.K, w / v.width, h / v.height))
    return torch.from_numpy(np.stack(images)), Ks


def _renderer(backend: str):
    if backend == "torch":
        return render_torch_params
    if backend == "gsplat":
        from navlab.envs.beogym.render_gsplat import render_gsplat_params

        return render_gsplat_params
    raise ValueError(f"refine.backend: expected torch or gsplat, got {backend!r}")


def refine_gaussians(
    gaussians: Gaussians,
    views: Sequence[View],
    settings: Refine,
    *,
    background: Sequence[float] = (0.0, 0.0, 0.0),
    seed: int = 0,
) -> tuple[Gaussians, float, float]:
    """Fits the Gaussians to the posed images (module docstring, step 4).

    Args:
        gaussians: the initial scene, in the views' frame.
        views: posed images.
        settings: steps, device, backend, downscale, step sizes.
        background: RGB behind the scene.
        seed: picks the image of each step.

    Returns:
        The refined scene and the mean L1 over the evaluation images before and after.
    """
    if settings.downscale < 1:
        raise ValueError(f"refine.downscale: expected >= 1, got {settings.downscale}")
    if set(settings.lr) != set(DEFAULT_LR):
        raise ValueError(
            f"refine.lr: expected the keys {sorted(DEFAULT_LR)}, got {sorted(settings.lr)}"
        )
    render = _renderer(settings.backend)
    device = torch.device(settings.device)
    targets, Ks = _targets(views, settings.downscale)
    targets = targets.to(device)
    viewmats = [v.viewmat() for v in views]
    g = gaussians_to_torch(gaussians, device)
    opac = g["opacities"].clamp(1e-6, 1 - 1e-6)
    raw = {
        "means": g["means"],
        "scales": torch.log(g["scales"]),
        "quats": g["quats"],
        "opacities": torch.log(opac / (1 - opac)),
        "sh": g["sh"][:, :1],
        "sh_rest": g["sh"][:, 1:],
    }
    raw = {k: v.clone().requires_grad_() for k, v in raw.items()}
    lr = dict(settings.lr) | {"sh_rest": settings.lr["sh"] / 20}
    optimiser = torch.optim.Adam([{"params": [raw[k]], "lr": lr[k]} for k in raw], eps=1e-15)

    def loss_at(i: int) -> torch.Tensor:
        h, w = targets.shape[1:3]
        image = render(
            raw["means"],
            raw["quats"],
            torch.exp(raw["scales"]),
            torch.sigmoid(raw["opacities"]),
            torch.cat([raw["sh"], raw["sh_rest"]], dim=1),
            gaussians.sh_degree,
            viewmats[i],
            Ks[i],
            w,
            h,
            background,
        )
        return (image - targets[i].to(image.dtype) / 255.0).abs().mean()

    evaluation = np.unique(np.linspace(0, len(views) - 1, settings.eval_images).round().astype(int))

    def evaluate() -> float:
        with torch.no_grad():
            return float(np.mean([loss_at(int(i)).item() for i in evaluation]))

    before = evaluate()
    rng = np.random.default_rng(seed)
    for _ in range(settings.steps):
        optimiser.zero_grad(set_to_none=True)
        loss_at(int(rng.integers(len(views)))).backward()
        optimiser.step()
    after = evaluate()
    with torch.no_grad():
        refined = Gaussians(
            means=raw["means"].cpu().numpy(),
            quats=torch.nn.functional.normalize(raw["quats"], dim=-1).cpu().numpy(),
            scales=torch.exp(raw["scales"]).cpu().numpy(),
            opacities=torch.sigmoid(raw["opacities"]).cpu().numpy(),
            sh=torch.cat([raw["sh"], raw["sh_rest"]], dim=1).cpu().numpy(),
            sh_degree=gaussians.sh_degree,
        )
    return refined, before, after


def build_sector_splat(
    session: str | Path,
    sector: Sector,
    *,
    max_gaussians: int = 200_000,
    voxel_m: float = 0.05,
    colour_views: int = 2,
    opacity: float = 0.5,
    sh_degree: int = 0,
    background: Sequence[float] = (0.0, 0.0, 0.0),
    refine: Refine = Refine(),
    seed: int = 0,
) -> SplatSector:
    """Builds and writes one sector's ``splat.ply`` (module docstring, steps 1-5 but the graph).

    Args:
        session: the session directory.
        sector: a node of its sequence graph, with a ``cloud`` file.
        max_gaussians: the most Gaussians to write.
        voxel_m: the smallest voxel side of the downsampling.
        colour_views: images per camera that colour each scan.
        opacity: initial opacity.
        sh_degree: SH degree of the file.
        background: RGB behind the scene during refinement.
        refine: refinement settings.
        seed: refinement's image order.

    Returns:
        What was made.
    """
    start = time.perf_counter()
    session = Path(session)
    if "cloud" not in sector.files:
        raise ValueError(
            f"{session / SEQUENCE_GRAPH}: node {sector.index} has no 'cloud' file; rebuild it "
            "(navlab-data data=campus_sectors)"
        )
    cloud_path = session / sector.files["cloud"]
    points = np.load(cloud_path)[:, :3].astype(np.float64)
    rows = _scan_rows(session, sector, cloud_path, len(points))
    views = sector_views(session, sector)
    if not views:
        raise ValueError(f"sector {sector.index}: no image lies in its stamp interval")
    colours = colour_points(points, rows, sector.scan_stamps_ns, views, colour_views=colour_views)
    seen = ~np.isnan(colours[:, 0])
    if seen.sum() < 2:
        raise ValueError(f"sector {sector.index}: fewer than 2 of its points are seen by an image")
    means, rgb, voxel = voxel_downsample(
        points[seen], colours[seen], voxel_m=voxel_m, max_points=max_gaussians
    )
    gaussians = init_gaussians(means, rgb, opacity=opacity, sh_degree=sh_degree)
    before = after = None
    if refine.steps > 0:
        gaussians, before, after = refine_gaussians(
            gaussians, views, refine, background=background, seed=seed
        )
    path = sector_dir(session, sector.index) / SPLAT_NAME
    save_ply(path, gaussians)
    return SplatSector(
        index=sector.index,
        path=path,
        num_points=len(points),
        coloured=int(seen.sum()),
        num_gaussians=len(gaussians),
        voxel_m=voxel,
        loss_before=before,
        loss_after=after,
        seconds=time.perf_counter() - start,
    )


def build_splat_sectors(
    session: str | Path, *, refine: Mapping[str, Any] | None = None, **options: Any
) -> list[SplatSector]:
    """Builds every sector's splat and lists it in the sequence graph (module docstring).

    Args:
        session: a session with ``sequence_graph.json``.
        refine: :class:`Refine` fields.
        **options: :func:`build_sector_splat` keyword arguments.

    Returns:
        One record per sector, in the graph's order.

    Raises:
        FileNotFoundError: the session has no sequence graph.
    """
    session = Path(session)
    _complete(session)
    graph_path = session / SEQUENCE_GRAPH
    if not graph_path.is_file():
        raise FileNotFoundError(
            f"{graph_path}: missing (run navlab-data data=campus_sectors first)"
        )
    graph = read_sequence_graph(graph_path)
    settings = Refine(**(refine or {}))
    made = [
        build_sector_splat(session, s, refine=settings, **options)
        for s in tqdm(graph.nodes, desc="splats", unit="sector")
    ]
    nodes = [
        dataclasses.replace(s, files={**s.files, "splat": m.path.relative_to(session).as_posix()})
        for s, m in zip(graph.nodes, made, strict=True)
    ]
    write_sequence_graph(graph_path, nodes)
    return made
