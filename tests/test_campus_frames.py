"""A campus session's images as a play frame dataset, sampled by TCN and multi-view samplers."""

import functools
import json
import shutil

import cv2
import numpy as np
import pytest

from datamodules.campus import CampusDataModule
from navlab.campus import write_synthetic_session
from navlab.campus.frames import MultiViewSampler, write_campus_frames
from navlab.campus.ingest import ingest
from navlab.campus.sectors import SEQUENCE_GRAPH, read_sequence_graph
from navlab.campus.session import build_sectors, image_stamps
from navlab.campus.sync import session_images
from navlab.samplers import PlayIndex, TCNSampler
from navlab.storage import FrameDataset

SIZE = 16
CAMERAS = 3
FRAME_PERIOD_NS = 10**9 // 15  # the synthetic cameras fire at 15 Hz


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    from navlab.campus.sync import estimate_offsets

    root = tmp_path_factory.mktemp("campus_frames")
    truth = write_synthetic_session(
        root / "bags", seed=2, cameras=CAMERAS, seconds=3.0, width=64, height=48, formats=("ros1",)
    )
    session = ingest(
        [truth.bags["ros1"]],
        root / "session",
        extrinsics=truth.T_lidar_cam,
        progress=False,
        **truth.topics,
    )
    estimate_offsets(session, percentile=100.0, threshold_px=0.2)
    plain = write_campus_frames(session, root / "frames" / "plain", size=SIZE, progress=False)
    build_sectors(session, images_per_sector=50)
    sectored = write_campus_frames(session, root / "frames" / "sectored", size=SIZE, progress=False)
    return root, session, FrameDataset(plain), FrameDataset(sectored)


def _episode_rows(ds):
    starts, ends = ds.episodes()
    return [np.arange(a, b) for a, b in zip(starts, ends, strict=True)]


def _check_play_layout(ds):
    rows = _episode_rows(ds)
    for r in rows:
        assert np.all(np.diff(ds.column("stamp_ns")[r]) > 0)  # time order
        assert len(set(ds.column("camera")[r])) == len(set(ds.column("sector")[r])) == 1
        truncated = ds.column("truncated")[r]
        assert truncated[-1] and not truncated[:-1].any()
    assert not ds.column("terminal").any() and not ds.column("reward").any()
    assert ds.manifest["num_episodes"] == len(rows)
    return rows


def test_without_sectors_one_episode_per_camera_with_synced_stamps_and_resized_jpegs(made):
    _, session, plain, _ = made
    rows = _check_play_layout(plain)
    files = session_images(session)
    synced = image_stamps(session)
    assert len(rows) == CAMERAS and (plain.column("sector") == -1).all()
    for r, cam in zip(rows, sorted(files), strict=True):
        assert (plain.column("camera")[r] == cam).all()
        np.testing.assert_array_equal(plain.column("stamp_ns")[r], synced[cam])
    # frames: the JPEGs read independently (RGB first, then resized; INTER_AREA is per channel)
    for i in (0, len(plain) // 2, len(plain) - 1):
        cam = int(plain.column("camera")[i])
        stamp = int(plain.column("stamp_ns")[i])
        path = files[cam][int(np.flatnonzero(synced[cam] == stamp)[0])][1]
        rgb = cv2.imread(str(path))[:, :, ::-1]
        expected = cv2.resize(np.ascontiguousarray(rgb), (SIZE, SIZE), interpolation=cv2.INTER_AREA)
        np.testing.assert_array_equal(plain.frames([i])[0], expected.transpose(2, 0, 1))
    meta = plain.manifest["meta"]
    assert meta["session"] == str(session.resolve()) and meta["session_complete"] is True
    assert SEQUENCE_GRAPH not in meta["sha256"] and "manifest.json" in meta["sha256"]


def test_with_sectors_one_episode_per_sector_and_camera(made):
    _, session, plain, sectored = made
    rows = _check_play_layout(sectored)
    nodes = read_sequence_graph(session / SEQUENCE_GRAPH).nodes
    assert len(nodes) >= 2
    pairs = [
        (int(sectored.column("sector")[r[0]]), int(sectored.column("camera")[r[0]])) for r in rows
    ]
    assert pairs == sorted(pairs) and len(set(pairs)) == len(pairs) == len(nodes) * CAMERAS
    bounds = {s.index: (s.image_first_ns, s.image_last_ns) for s in nodes}
    for r, (sector, _) in zip(rows, pairs, strict=True):
        first, last = bounds[sector]
        stamps = sectored.column("stamp_ns")[r]
        assert first <= stamps.min() and stamps.max() <= last
    # the same images as without sectors, only cut differently
    assert len(sectored) == len(plain)
    assert sorted(sectored.column("stamp_ns")) == sorted(plain.column("stamp_ns"))


def test_existing_output_is_kept_or_refused(made):
    root, session, _, sectored = made
    manifest = sectored.root / "manifest.json"
    before = manifest.stat().st_mtime_ns
    assert write_campus_frames(session, sectored.root, size=SIZE, progress=False) == sectored.root
    assert manifest.stat().st_mtime_ns == before
    with pytest.raises(ValueError, match="another session or settings"):
        write_campus_frames(session, sectored.root, size=SIZE + 4, progress=False)
    # the plain dataset predates the sequence graph: stale, so it is refused too
    with pytest.raises(ValueError, match="another session or settings"):
        write_campus_frames(session, root / "frames" / "plain", size=SIZE, progress=False)


def test_incomplete_session_is_refused(made, tmp_path):
    _, session, _, _ = made
    partial = tmp_path / "partial"
    shutil.copytree(session / "images", partial / "images")
    shutil.copy(session / "sync.json", partial / "sync.json")
    manifest = json.loads((session / "manifest.json").read_text())
    (partial / "manifest.json").write_text(json.dumps({**manifest, "complete": False}))
    with pytest.raises(ValueError, match=r"partial/manifest.json: the session is incomplete"):
        write_campus_frames(partial, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()


def _module(made, sampler, **kwargs):
    root, *_ = made
    return CampusDataModule(
        root / "frames",
        sampler,
        games=["sectored"],
        batch_size=8,
        **{"val_fraction": 0.2, **kwargs},
    )


def test_tcn_triplets_through_the_datamodule(made):
    *_, sectored = made
    dm = _module(made, functools.partial(TCNSampler, pos_distance=3))
    dm.setup()
    batch = dm.train_set[0]
    assert set(batch) == {"anchor", "positive", "negative"}
    for v in batch.values():
        assert tuple(v.shape) == (8, 3, SIZE, SIZE)
    drawn = dm.train_set.sampler.sample(np.random.default_rng(0), 64)
    episode = sectored.column("episode")
    assert (episode[drawn["anchor"]] == episode[drawn["positive"]]).all()
    assert (episode[drawn["anchor"]] == episode[drawn["negative"]]).all()
    np.testing.assert_array_equal(
        batch["anchor"].numpy(),
        sectored.frames(
            dm.train_set.sampler.sample(np.random.default_rng([dm.seed, 0]), 8)["anchor"]
        ),
    )


def test_multi_view_batches_hold_each_camera_within_one_frame_period(made):
    *_, sectored = made
    dm = _module(made, MultiViewSampler, val_fraction=0.0)
    dm.setup()
    sampler = dm.train_set.sampler
    assert sampler.frame_keys == tuple(f"view_{i}" for i in range(1, CAMERAS + 1))
    batch = dm.train_set[0]
    assert all(tuple(batch[k].shape) == (8, 3, SIZE, SIZE) for k in sampler.frame_keys)
    drawn = sampler.sample(np.random.default_rng(1), 200)
    views = np.stack([drawn[k] for k in sampler.frame_keys], 1)
    cams = sectored.column("camera")[views]
    assert (cams == np.arange(1, CAMERAS + 1)).all()
    stamps = sectored.column("stamp_ns")[views]
    assert (stamps.max(1) - stamps.min(1) <= FRAME_PERIOD_NS).all()
    # the moment is one of the views (a frame of the split); every view is its camera's frame
    # nearest that moment
    own = [
        np.sort(sectored.column("stamp_ns")[cams[0, j] == sectored.column("camera")])
        for j in range(CAMERAS)
    ]
    for row in stamps[:50]:
        nearest = [
            all(abs(row[j] - t) == np.abs(own[j] - t).min() for j in range(CAMERAS)) for t in row
        ]
        assert any(nearest), row


def test_multi_view_sampler_needs_the_camera_columns_and_named_cameras(made):
    with pytest.raises(TypeError, match="CampusDataModule"):
        MultiViewSampler(PlayIndex.from_episodes([0], [10]))
    dm = _module(made, functools.partial(MultiViewSampler, cameras=[1, 9]), val_fraction=0.0)
    with pytest.raises(ValueError, match=r"camera\(s\) \[9\]"):
        dm.setup()


def test_missing_dataset_names_the_builder(made):
    root, *_ = made
    dm = CampusDataModule(root / "frames", TCNSampler, games=["nope"])
    with pytest.raises(FileNotFoundError, match="navlab-data data=campus_frames data.name=nope"):
        dm.setup()
