"""Mesh metrics (meshedup.eval.mesh_metrics) on hand-made meshes with known answers."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from meshedup.eval import mesh_metrics as mm
from meshedup.recon.quality import scene_of

SIDE = 10.0
"""Square planes of SIDE x SIDE metres in z = const."""


def plane(x0: float, x1: float, z: float, side: float = SIDE) -> o3d.geometry.TriangleMesh:
    v = np.array([[x0, 0, z], [x1, 0, z], [x1, side, z], [x0, side, z]], float)
    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v),
                                     o3d.utility.Vector3iVector(np.array([[0, 1, 2], [0, 2, 3]])))


def grid(step: float, x1: float = SIDE, z: float = 0.0) -> np.ndarray:
    """Cell centres of a step grid on [0, x1] x [0, SIDE] at height z."""
    xs = np.arange(step / 2, x1, step)
    ys = np.arange(step / 2, SIDE, step)
    x, y = np.meshgrid(xs, ys)
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], 1)


def test_fscore_formula() -> None:
    d_m = np.array([0.0, 0.1, 0.3, 0.6])
    d_r = np.array([0.05, 0.25])
    f = mm.fscore(d_m, d_r, 0.2)
    assert f["precision"] == 0.5 and f["recall"] == 0.5 and f["f"] == pytest.approx(0.5)
    f = mm.fscore(d_m, d_r, 0.3)
    assert f["precision"] == 0.75 and f["recall"] == 1.0
    assert f["f"] == pytest.approx(2 * 0.75 / 1.75)
    assert mm.fscore(d_m, d_r, 0.01)["f"] == 0.0


def test_plane_offset_by_known_distance() -> None:
    offset = 0.15
    truth = plane(0, SIDE, 0.0)
    mesh = plane(0, SIDE, offset)
    m, samples, d = mm.compare(mesh, scene_of(truth), grid(0.1), [0.1, 0.2, 0.5], 0.2, 0.05, 0)
    assert m["accuracy_median"] == pytest.approx(offset, abs=1e-5)
    assert m["accuracy_p90"] == pytest.approx(offset, abs=1e-5)
    assert m["chamfer"] == pytest.approx(offset, abs=1e-5)
    assert m["completeness"] == 1.0
    assert m["fscore"]["0.1"] == {"precision": 0.0, "recall": 0.0, "f": 0.0}
    for tau in ("0.2", "0.5"):
        assert m["fscore"][tau]["f"] == pytest.approx(1.0)
    assert m["area_m2"] == pytest.approx(SIDE * SIDE)
    assert len(samples) == int(np.ceil(SIDE * SIDE / 0.05 ** 2)) == m["samples"]


def test_half_plane_recall_and_precision() -> None:
    """A mesh covering x in [0, 5] of a 10 m truth: precision 1; recall = the truth within tau of
    it = cell centres with x <= 5 + tau."""
    truth = plane(0, SIDE, 0.0)
    mesh = plane(0, SIDE / 2, 0.0)
    m, _, _ = mm.compare(mesh, scene_of(truth), grid(0.1), [0.2], 0.2, 0.05, 0)
    f = m["fscore"]["0.2"]
    assert f["precision"] == 1.0
    assert f["recall"] == pytest.approx(0.52)  # centres 0.05 .. 5.15 of 0.05 .. 9.95
    assert f["f"] == pytest.approx(2 * 0.52 / 1.52)
    assert m["completeness"] == pytest.approx(0.52)
    assert m["accuracy_median"] == pytest.approx(0.0, abs=1e-5)


def test_sampling_is_uniform_seeded_and_on_the_surface() -> None:
    mesh = plane(0, SIDE, 2.0)
    a = mm.sample_surface(mesh, 0.1, seed=3)
    b = mm.sample_surface(mesh, 0.1, seed=3)
    np.testing.assert_array_equal(a, b)
    assert len(a) == 10000
    assert np.allclose(a[:, 2], 2.0)
    assert a[:, :2].min() >= 0 and a[:, :2].max() <= SIDE
    # uniform by area: each half of the square holds half the points (binomial sd 0.005)
    assert np.mean(a[:, 0] < SIDE / 2) == pytest.approx(0.5, abs=0.02)
    assert np.mean(a[:, 1] < SIDE / 2) == pytest.approx(0.5, abs=0.02)


def test_errors() -> None:
    empty = o3d.geometry.TriangleMesh()
    with pytest.raises(mm.MeshMetricsError, match="cam: mesh has no triangles"):
        mm.sample_surface(empty, 0.1, 0, "cam")
    with pytest.raises(mm.MeshMetricsError, match="spacing"):
        mm.sample_surface(plane(0, 1, 0), 0.0, 0)
    with pytest.raises(mm.MeshMetricsError, match="no points"):
        mm.compare(plane(0, 1, 0), scene_of(plane(0, 1, 0)), np.zeros((0, 3)), [0.1], 0.2, 0.1, 0)


def test_error_colours_span_the_scale() -> None:
    c = mm.error_colours(np.array([0.0, 0.5, 1.0, 7.0]), cap=1.0)
    assert c.shape == (4, 3)
    np.testing.assert_allclose(c[2], c[3])  # capped
    assert not np.allclose(c[0], c[2])
    coloured, d = mm.error_coloured_mesh(plane(0, 1, 0.3, 1.0), scene_of(plane(0, 1, 0, 1.0)), 1.0)
    np.testing.assert_allclose(d, 0.3, atol=1e-6)
    assert coloured.has_vertex_colors()
