"""INRIA .ply I/O of BeoGym Gaussian scenes, checked against files written directly with plyfile."""

from pathlib import Path

import numpy as np
import pytest
from plyfile import PlyData, PlyElement

from navlab.envs.beogym import Gaussians, load_ply, save_ply


def _inria_names(n_rest: int) -> list[str]:
    return (
        ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
        + [f"f_rest_{i}" for i in range(n_rest)]
        + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    )


def _write_raw(path: Path, raw: dict[str, np.ndarray], drop: str | None = None) -> None:
    names = [name for name in raw if name != drop]
    records = np.empty(len(raw["x"]), dtype=[(name, "f4") for name in names])
    for name in names:
        records[name] = raw[name]
    PlyData([PlyElement.describe(records, "vertex")]).write(str(path))


def _raw(n: int, n_rest: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {name: rng.normal(size=n).astype(np.float32) for name in _inria_names(n_rest)}


@pytest.mark.parametrize("degree", [0, 3])
def test_load_activates_and_orders_like_inria(tmp_path, degree):
    k = (degree + 1) ** 2
    raw = _raw(7, 3 * (k - 1))
    path = tmp_path / "scene.ply"
    _write_raw(path, raw)
    g = load_ply(path)
    assert g.sh_degree == degree and g.sh.shape == (7, k, 3)
    np.testing.assert_allclose(g.means[:, 1], raw["y"])
    np.testing.assert_allclose(g.opacities, 1 / (1 + np.exp(-raw["opacity"])), rtol=1e-6)
    np.testing.assert_allclose(g.scales[:, 2], np.exp(raw["scale_2"]), rtol=1e-6)
    q = np.stack([raw[f"rot_{i}"] for i in range(4)], 1)
    np.testing.assert_allclose(g.quats, q / np.linalg.norm(q, axis=1, keepdims=True), rtol=1e-5)
    np.testing.assert_allclose(g.sh[:, 0, 1], raw["f_dc_1"])
    if degree == 3:
        # Channel-major: f_rest 0..14 are R's coefficients 1..15, then 15 of G, then 15 of B.
        np.testing.assert_allclose(g.sh[:, 1, 0], raw["f_rest_0"])
        np.testing.assert_allclose(g.sh[:, 15, 0], raw["f_rest_14"])
        np.testing.assert_allclose(g.sh[:, 1, 1], raw["f_rest_15"])
        np.testing.assert_allclose(g.sh[:, 4, 2], raw["f_rest_33"])


@pytest.mark.parametrize("degree", [0, 3])
def test_save_round_trip_in_inria_layout(tmp_path, degree):
    k = (degree + 1) ** 2
    src = tmp_path / "src.ply"
    _write_raw(src, _raw(5, 3 * (k - 1), seed=1))
    g = load_ply(src)
    out = tmp_path / "out.ply"
    save_ply(out, g)
    assert [p.name for p in PlyData.read(str(out))["vertex"].properties] == _inria_names(
        3 * (k - 1)
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.ply", "src.ply"]  # no temp left
    back = load_ply(out)
    assert back.sh_degree == degree
    for name in ("means", "quats", "scales", "opacities", "sh"):
        np.testing.assert_allclose(getattr(back, name), getattr(g, name), rtol=1e-5, atol=1e-6)


def test_missing_property_names_file_and_property(tmp_path):
    path = tmp_path / "broken.ply"
    _write_raw(path, _raw(3, 9), drop="rot_2")
    with pytest.raises(ValueError, match=r"broken\.ply.*'rot_2'"):
        load_ply(path)


def test_wrong_f_rest_count_names_file_and_count(tmp_path):
    path = tmp_path / "odd.ply"
    _write_raw(path, _raw(3, 10))
    with pytest.raises(ValueError, match=r"odd\.ply: 10 f_rest"):
        load_ply(path)


def test_non_finite_value_is_rejected(tmp_path):
    raw = _raw(3, 0)
    raw["scale_1"][2] = np.nan
    path = tmp_path / "nan.ply"
    _write_raw(path, raw)
    with pytest.raises(ValueError, match=r"nan\.ply.*'scale_1'.*non-finite"):
        load_ply(path)


def test_gaussians_checks_shapes():
    with pytest.raises(ValueError, match=r"Gaussians\.sh: expected shape \(2, 4, 3\)"):
        Gaussians(
            means=np.zeros((2, 3)),
            quats=np.tile([1.0, 0, 0, 0], (2, 1)),
            scales=np.ones((2, 3)),
            opacities=np.full(2, 0.5),
            sh=np.zeros((2, 1, 3)),
            sh_degree=1,
        )
