"""Street centreline and the ego vehicle's camera trajectory.

Frames: the street is built in a ground frame G (x along the initial driving direction, y
left, z up, origin on the road centreline below the first pose, road surface at z = 0). The
KITTI world frame W is cam0 of the first pose; :attr:`Trajectory.T_W_G` converts
(:meth:`Trajectory.poses_world`). Camera axes follow KITTI: x right, y down, z forward.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from meshedup.core.config import SynthConfig
from meshedup.core.errors import InputError
from meshedup.core.exact import mm, norm, rigid_inverse

R_BODY_CAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""Camera axes (x right, y down, z forward) in the body frame (x forward, y left, z up)."""


def uniform(rng: np.random.Generator, lo_hi: list[float], size: int | None = None) -> np.ndarray | float:
    """Draw from U[lo, hi] given a ``[min, max]`` params pair."""
    if len(lo_hi) != 2 or lo_hi[0] > lo_hi[1]:
        raise InputError(f"synth: expected a [min, max] pair with min <= max, got {lo_hi}")
    return rng.uniform(lo_hi[0], lo_hi[1], size)


@dataclass
class Centreline:
    """Road centreline sampled every ``ds`` metres of arc length: s (K,), xy (K, 2), heading (K,)."""

    s: np.ndarray
    xy: np.ndarray
    heading: np.ndarray

    def point(self, s: np.ndarray | float) -> np.ndarray:
        """(…, 2) centreline position(s) at arc length ``s`` (m)."""
        s = np.asarray(s, dtype=np.float64)
        return np.stack([np.interp(s, self.s, self.xy[:, 0]), np.interp(s, self.s, self.xy[:, 1])], -1)

    def tangent(self, s: np.ndarray | float) -> np.ndarray:
        """(…, 2) unit driving direction at ``s``."""
        h = np.interp(np.asarray(s, dtype=np.float64), self.s, self.heading)
        return np.stack([np.cos(h), np.sin(h)], -1)

    def normal(self, s: np.ndarray | float) -> np.ndarray:
        """(…, 2) unit left normal at ``s``."""
        t = self.tangent(s)
        return np.stack([-t[..., 1], t[..., 0]], -1)

    def offset(self, s: np.ndarray | float, d: np.ndarray | float, z: np.ndarray | float = 0.0) -> np.ndarray:
        """(…, 3) point at arc length ``s``, lateral offset ``d`` (left positive), height ``z``."""
        p = self.point(s) + np.asarray(d, dtype=np.float64)[..., None] * self.normal(s)
        z = np.broadcast_to(np.asarray(z, dtype=np.float64), p.shape[:-1])
        return np.concatenate([p, z[..., None]], -1)


def make_centreline(cfg: SynthConfig, rng: np.random.Generator, s_min: float, s_max: float,
                    ds: float) -> Centreline:
    """Piecewise-constant-curvature centreline over [s_min, s_max], with s = 0 at the origin
    heading along +x."""
    v = cfg.vehicle
    s = np.arange(s_min, s_max + ds, ds)
    kappa = np.zeros_like(s)
    start = s_min
    while start < s_max:
        length = float(uniform(rng, v.segment_length))
        if rng.random() >= v.straight_prob:
            kappa[(s >= start) & (s < start + length)] = rng.choice([-1.0, 1.0]) / float(uniform(rng, v.curve_radius))
        start += length
    heading = np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * ds)])
    xy = np.zeros((len(s), 2))
    mid = heading[:-1] + 0.5 * np.diff(heading)
    xy[1:] = np.cumsum(np.stack([np.cos(mid), np.sin(mid)], 1) * ds, axis=0)
    # Re-anchor: s = 0 at the origin, heading 0.
    h0 = np.interp(0.0, s, heading)
    p0 = np.array([np.interp(0.0, s, xy[:, 0]), np.interp(0.0, s, xy[:, 1])])
    c, sn = np.cos(-h0), np.sin(-h0)
    Rz = np.array([[c, -sn], [sn, c]])
    return Centreline(s=s, xy=mm(xy - p0, Rz.T), heading=heading - h0)


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation (3x3) about unit ``axis`` by ``angle`` radians."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * mm(K, K)


@dataclass
class Trajectory:
    """Ego motion: arc length s (F,) m, lateral offset d (F,) m, cam0 -> G poses (F, 4, 4)."""

    s: np.ndarray
    d: np.ndarray
    T_G_cam0: np.ndarray

    @property
    def T_W_G(self) -> np.ndarray:
        """4x4 from the ground frame to the KITTI world frame (cam0 of frame 0)."""
        return rigid_inverse(self.T_G_cam0[0])

    def poses_world(self) -> np.ndarray:
        """(F, 4, 4) cam0 -> world (KITTI poses file)."""
        return mm(self.T_W_G[None], self.T_G_cam0)


def lane_centre(cfg: SynthConfig, lane: int) -> float:
    """Lateral offset (m, left positive) of lane ``lane`` counted from the right (0 = rightmost)."""
    sc = cfg.scene
    return (lane + 0.5 - sc.lanes / 2.0) * sc.lane_width


def travel(cfg: SynthConfig, rng: np.random.Generator) -> np.ndarray:
    """(frames,) arc length of each frame along the street, m: 0, then ~``cfg.step`` per frame."""
    steps = cfg.step * (1.0 + cfg.vehicle.step_jitter * rng.standard_normal(max(cfg.frames - 1, 0)))
    return np.concatenate([[0.0], np.cumsum(np.maximum(steps, 0.0))])


def make_trajectory(cfg: SynthConfig, line: Centreline, s: np.ndarray, rng: np.random.Generator) -> Trajectory:
    """Ego vehicle in the rightmost lane at arc lengths ``s`` (frames,), with slow wobbles."""
    v = cfg.vehicle
    n = len(s)

    def wobble(amp: float) -> np.ndarray:
        period = float(uniform(rng, v.wobble_period))
        phase = rng.uniform(0.0, 2.0 * np.pi)
        return amp * (np.sin(2.0 * np.pi * s / period + phase) - np.sin(phase))

    d = lane_centre(cfg, 0) + wobble(v.lateral_wobble)
    yaw, pitch, roll = (np.deg2rad(wobble(a)) for a in (v.yaw_wobble, v.pitch_roll, v.pitch_roll))
    T = np.tile(np.eye(4), (n, 1, 1))
    heading = np.interp(s, line.s, line.heading) + yaw
    for i in range(n):
        c, sn = np.cos(heading[i]), np.sin(heading[i])
        R_body = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
        R_body = mm(mm(R_body, _rot(np.array([0.0, 1.0, 0.0]), pitch[i])), _rot(np.array([1.0, 0.0, 0.0]), roll[i]))
        T[i, :3, :3] = mm(R_body, R_BODY_CAM)
        T[i, :3, 3] = line.offset(s[i], d[i], v.cam0_height)
    return Trajectory(s=s, d=d, T_G_cam0=T)


def rotation(axis: np.ndarray, degrees: float) -> np.ndarray:
    """3x3 rotation about ``axis`` by ``degrees``."""
    return _rot(axis, np.deg2rad(degrees))
