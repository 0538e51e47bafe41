"""Mesh-to-mesh metrics against a reference surface (the true scene, or on real data the laser
mesh): accuracy, completeness, Chamfer distance and the Tanks and Temples F-score.

Both surfaces are compared as point sets:

- the mesh under test is sampled uniformly by area (:func:`sample_surface`: one point per
  ``spacing``² of surface on average, seeded, so reruns are identical);
- the reference is the part of it the cameras saw within range (``meshedup.recon.quality.visible_truth``,
  thinned to one point per ``spacing`` voxel), so surfaces no camera could see do not count
  against completeness.

With ``d_m`` = distance of each mesh sample to the reference surface and ``d_r`` = distance of each
reference point to the mesh surface (exact point-to-triangle distances, open3d ray-casting scene):

- accuracy: median and 90th percentile of ``d_m`` (metres);
- completeness: fraction of ``d_r`` within a tolerance;
- Chamfer: ``(mean d_m + mean d_r) / 2`` (metres, symmetric L1);
- at each threshold τ: precision = fraction of ``d_m`` <= τ, recall = fraction of ``d_r`` <= τ,
  F = 2PR / (P + R) (Knapitsch et al., Tanks and Temples, 2017). Tanks and Temples samples at
  τ/2; one sampling at ``spacing`` = (smallest τ)/2 serves every τ (precision and recall are
  area fractions, which a denser sampling estimates with less noise, not differently). The
  default run samples every 0.1 m (τ/2 of the headline τ = 0.2 m; 0.05 m took about a minute per
  fold on 2 cores), so the 0.1 m F-score is estimated from a sampling at τ, not τ/2.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from meshedup.core.errors import InputError
from meshedup.recon.quality import distances, scene_of


class MeshMetricsError(InputError):
    """A mesh that cannot be scored (no triangles, zero area) or bad settings."""


def _o3d() -> Any:
    import open3d as o3d

    return o3d


def surface_area(mesh: Any) -> float:
    """Total triangle area (m²) of an open3d TriangleMesh."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    t = np.asarray(mesh.triangles, dtype=np.int64)
    if len(t) == 0:
        return 0.0
    return float(0.5 * np.linalg.norm(np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]), axis=1).sum())


def sample_surface(mesh: Any, spacing: float, seed: int, what: str = "mesh") -> np.ndarray:
    """(N, 3) float64 points uniform by area on the mesh, N = ceil(area / spacing²).

    Raises:
        MeshMetricsError: ``spacing`` <= 0, or a mesh without triangles or area (named ``what``).
    """
    if spacing <= 0:
        raise MeshMetricsError(f"sample spacing must be > 0, got {spacing}")
    v = np.asarray(mesh.vertices, dtype=np.float64)
    t = np.asarray(mesh.triangles, dtype=np.int64)
    if len(t) == 0:
        raise MeshMetricsError(f"{what}: mesh has no triangles")
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    areas = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    total = float(areas.sum())
    if not total > 0:
        raise MeshMetricsError(f"{what}: mesh has zero surface area")
    n = int(np.ceil(total / spacing ** 2))
    rng = np.random.default_rng(seed)
    cdf = np.cumsum(areas)
    tri = np.minimum(np.searchsorted(cdf, rng.random(n) * cdf[-1], side="right"), len(t) - 1)
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w0, w1, w2 = 1.0 - s, s * (1.0 - r2), s * r2
    return w0[:, None] * a[tri] + w1[:, None] * b[tri] + w2[:, None] * c[tri]


def fscore(d_mesh: np.ndarray, d_ref: np.ndarray, tau: float) -> dict[str, float]:
    """Precision (``d_mesh`` <= τ), recall (``d_ref`` <= τ) and their harmonic mean F."""
    p = float(np.mean(d_mesh <= tau)) if len(d_mesh) else 0.0
    r = float(np.mean(d_ref <= tau)) if len(d_ref) else 0.0
    f = 2 * p * r / (p + r) if p + r > 0 else 0.0
    return {"precision": p, "recall": r, "f": f}


def tau_key(tau: float) -> str:
    """JSON key of a threshold: 0.2 -> ``"0.2"``."""
    return f"{float(tau):g}"


def compare(mesh: Any, ref_scene: Any, ref_points: np.ndarray, taus: Sequence[float],
            completeness_tol: float, spacing: float, seed: int,
            what: str = "mesh") -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
    """Every metric of the module docstring for one mesh.

    Args:
        mesh: open3d TriangleMesh under test.
        ref_scene: RaycastingScene of the reference surface (``meshedup.recon.quality.scene_of``).
        ref_points: (M, 3) reference points (the seen part of the reference surface).
        taus: F-score thresholds, metres.
        completeness_tol: completeness tolerance, metres.
        spacing: mesh sampling spacing, metres (see :func:`sample_surface`).
        seed: sampling seed.
    Returns:
        ``(metrics, samples (N, 3), d_mesh (N,))``: the samples and their distances, for pictures.
    """
    if len(ref_points) == 0:
        raise MeshMetricsError(f"{what}: the reference has no points seen by the cameras")
    samples = sample_surface(mesh, spacing, seed, what)
    d_m = distances(ref_scene, samples).astype(np.float64)
    d_r = distances(scene_of(mesh), ref_points).astype(np.float64)
    out: dict[str, Any] = {
        "accuracy_median": float(np.median(d_m)),
        "accuracy_p90": float(np.percentile(d_m, 90)),
        "accuracy_mean": float(d_m.mean()),
        "completeness": float(np.mean(d_r <= completeness_tol)),
        "completeness_tol": float(completeness_tol),
        "completeness_mean": float(d_r.mean()),
        "chamfer": float((d_m.mean() + d_r.mean()) / 2),
        "fscore": {tau_key(t): fscore(d_m, d_r, t) for t in taus},
        "samples": int(len(samples)), "reference_points": int(len(ref_points)),
        "area_m2": surface_area(mesh), "triangles": int(len(mesh.triangles)),
    }
    return out, samples, d_m


def error_colours(d: np.ndarray, cap: float, cmap: str = "magma_r") -> np.ndarray:
    """(N, 3) float64 RGB in [0, 1] of distances ``d`` (N,) on a ``cmap`` scale 0..``cap`` metres
    (at and above ``cap``: the scale's end colour)."""
    from matplotlib import colormaps

    if cap <= 0:
        raise MeshMetricsError(f"error colour cap must be > 0, got {cap}")
    x = np.clip(np.asarray(d, dtype=np.float64) / cap, 0.0, 1.0)
    return colormaps[cmap](x)[:, :3]


def error_coloured_mesh(mesh: Any, ref_scene: Any, cap: float) -> tuple[Any, np.ndarray]:
    """A copy of ``mesh`` whose vertex colours show each vertex's distance to the reference
    (see :func:`error_colours`), and those distances (V,) in metres."""
    o3d = _o3d()
    out = o3d.geometry.TriangleMesh(mesh)
    d = distances(ref_scene, np.asarray(mesh.vertices)).astype(np.float64)
    out.vertex_colors = o3d.utility.Vector3dVector(error_colours(d, cap))
    return out, d
