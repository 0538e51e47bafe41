"""Small-matrix algebra with the same bits on every CPU (no BLAS, no LAPACK).

``a @ b``, ``np.dot``, ``np.linalg.norm`` and ``np.linalg.inv`` call OpenBLAS, which picks a
kernel for the CPU it runs on (Haswell, SkylakeX, Zen, Neoverse...); the kernels sum in different
orders and some fuse multiply-adds, so the last bit of a product depends on the machine
(measured: ``OPENBLAS_CORETYPE=Nehalem`` vs the default Haswell kernel changed meta.json's moving-car
poses and truth.ply's vertices, and the KITTI raw reader's poses). The synthetic geometry and the
poses converted from KITTI raw drives are written to files that DVC hashes (poses, calib.txt,
meta.json, truth.ply), so they are computed here instead as sums of elementwise
products in a fixed order: numpy's ``multiply`` and ``add`` round every element exactly (IEEE
754) whatever SIMD width they run with, and are never fused. Inner dimensions are 3 or 4: a few
elementwise passes per product.
"""

from __future__ import annotations

import numpy as np


def _float(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a)
    return a if a.dtype.kind in "fc" else a.astype(np.float64)


def mm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` (numpy's matmul shapes and broadcasting, 1-D operands included), summed over
    the inner index k = 0, 1, ... in order."""
    a, b = _float(a), _float(b)
    vec_a, vec_b = a.ndim == 1, b.ndim == 1
    if a.ndim == 0 or b.ndim == 0:
        raise ValueError("mm: scalar operands (use *)")
    if vec_a:
        a = a[None, :]
    if vec_b:
        b = b[:, None]
    k = a.shape[-1]
    if b.shape[-2] != k:
        raise ValueError(f"mm: shapes {a.shape} and {b.shape} do not chain")
    out = a[..., :, 0:1] * b[..., 0:1, :]
    for j in range(1, k):
        out = out + a[..., :, j:j + 1] * b[..., j:j + 1, :]
    if vec_a:
        out = out[..., 0, :]
    if vec_b:
        out = out[..., 0]
    return out


def norm(v: np.ndarray) -> np.ndarray:
    """Euclidean length over the last axis (a scalar for a vector): ``sqrt`` of the squares
    summed in order (``sqrt`` is exactly rounded)."""
    v = _float(v)
    s = v[..., 0] * v[..., 0]
    for j in range(1, v.shape[-1]):
        s = s + v[..., j] * v[..., j]
    return np.sqrt(s)


def rigid_inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid 4x4 transform(s) ``T`` (..., 4, 4): ``[R^T | -R^T t]``."""
    T = _float(T)
    R, t = T[..., :3, :3], T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -mm(Rt, t[..., None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def affine_inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of affine 4x4 transform(s) ``T`` (..., 4, 4; last row ``0 0 0 1``), for a linear
    part that need not be orthonormal (a calibration's rotations, printed to a few digits):
    ``[A^-1 | -A^-1 t]`` with ``A^-1`` the adjugate over the determinant, each cofactor a
    difference of two products (no LAPACK)."""
    T = _float(T)
    if T.shape[-2:] != (4, 4) or np.any(T[..., 3, :] != np.array([0.0, 0.0, 0.0, 1.0])):
        raise ValueError(f"affine_inverse: not affine 4x4 transform(s), shape {T.shape}")
    A, t = T[..., :3, :3], T[..., :3, 3]
    a, b, c = A[..., 0, 0], A[..., 0, 1], A[..., 0, 2]
    d, e, f = A[..., 1, 0], A[..., 1, 1], A[..., 1, 2]
    g, h, i = A[..., 2, 0], A[..., 2, 1], A[..., 2, 2]
    cof = [[e * i - f * h, f * g - d * i, d * h - e * g],
           [c * h - b * i, a * i - c * g, b * g - a * h],
           [b * f - c * e, c * d - a * f, a * e - b * d]]
    det = a * cof[0][0] + b * cof[0][1] + c * cof[0][2]
    out = np.zeros_like(T)
    for r in range(3):
        for col in range(3):
            out[..., r, col] = cof[col][r] / det  # the adjugate is the cofactors transposed
    out[..., :3, 3] = -mm(out[..., :3, :3], t[..., None])[..., 0]
    out[..., 3, 3] = 1.0
    return out
