"""Street layout: road, curbs, sidewalks, yards, facades with relief, cars, fences, poles, trees.

Everything is built in the ground frame G of :mod:`meshedup.synth.trajectory` (x along the
initial driving direction, y left, z up, road surface at z = 0) from ``synth.scene`` ranges and
one seed. Cross-section from the centreline outwards on each side: driving lanes, a parking
strip (parked cars), the curb, the sidewalk (poles, trees), a yard (fence along its front,
bushes, lawn) and the building facades at a per-building setback. Nothing is built for the sky.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from meshedup.core.config import SynthConfig
from meshedup.core.errors import InputError
from meshedup.synth import textures as tx
from meshedup.core.exact import mm, norm
from meshedup.synth.primitives import UP, Part, blob, box, concat, cylinder, frame_from_x, quad
from meshedup.synth.trajectory import Centreline, lane_centre, uniform

ROAD = "road"

GAP = 0.01
"""Offset (m) that keeps a surface off a coplanar neighbour (no z-fighting): tyre discs."""
FACADE_SAMPLES = 7
"""Points of the curved sidewalk edge checked against a straight facade (none may lie in front)."""


def _tint(values: list[float], what: str) -> tuple[float, float, float]:
    if len(values) != 3:
        raise InputError(f"synth.scene.{what} must have 3 values, got {values}")
    return (float(values[0]), float(values[1]), float(values[2]))


def _pick(rng: np.random.Generator, palette: list[list[float]], what: str) -> tuple[float, float, float]:
    if not palette:
        raise InputError(f"synth.scene.{what} is empty")
    return _tint(palette[int(rng.integers(len(palette)))], what)


@dataclass
class MovingCar:
    """A car that moves: parts in the car frame (x forward, y left, z up, origin on the road
    below its centre) and its car -> G pose per frame (F, 4, 4)."""

    parts: list[Part]
    poses: np.ndarray
    size: tuple[float, float, float]
    """(length, width, height), metres."""


@dataclass
class Lighting:
    """Sun direction (unit, G frame, pointing from the sun to the scene), levels, sky colour."""

    sun_direction: np.ndarray
    sun_intensity: float
    ambient: float
    sky_rgb: np.ndarray


@dataclass
class Scene:
    """The true scene: static parts, moving cars, texture images and their tile sizes."""

    static: list[Part]
    moving: list[MovingCar]
    textures: dict[str, np.ndarray]
    """Material name -> (H, W, 3) uint8 sRGB image."""
    tiles: dict[str, tuple[float, float]]
    """Material name -> metres covered by one texture repeat along (u, v)."""
    lighting: Lighting
    layout: dict = field(default_factory=dict)
    """Counts of objects by kind (for meta.json)."""

    def mean_colour(self, material: str) -> np.ndarray:
        """(3,) mean sRGB colour 0..1 of a material's texture."""
        return self.textures[material].reshape(-1, 3).mean(axis=0) / 255.0


def _strip(line: Centreline, s: np.ndarray, d0: float, d1: float, z: float, material: str,
           uv_mode: str = "metric") -> Part:
    """Horizontal strip over arc lengths ``s`` between lateral offsets d0 < d1 at height z."""
    if d0 >= d1:
        raise ValueError(f"strip {material}: d0 {d0} >= d1 {d1}")
    a = line.offset(s, np.full_like(s, d0), z)
    b = line.offset(s, np.full_like(s, d1), z)
    k = len(s)
    v = np.concatenate([a, b])
    i = np.arange(k - 1)
    f = np.concatenate([np.stack([i, i + 1, i + 1 + k], 1), np.stack([i, i + 1 + k, i + k], 1)])
    if uv_mode == "road":
        uv = np.concatenate([np.stack([np.full(k, d0), s], 1), np.stack([np.full(k, d1), s], 1)])
    else:
        uv = np.concatenate([np.stack([s, np.full(k, d0)], 1), np.stack([s, np.full(k, d1)], 1)])
    return Part(v, f, np.tile(UP, (2 * k, 1)), uv, material)


def _wall_strip(line: Centreline, s: np.ndarray, d: float, z0: float, z1: float, facing: float,
                material: str) -> Part:
    """Vertical strip along the street at lateral offset d from z0 to z1; normal = facing * left."""
    a = line.offset(s, np.full_like(s, d), z0)
    b = line.offset(s, np.full_like(s, d), z1)
    k = len(s)
    v = np.concatenate([a, b])
    i = np.arange(k - 1)
    if facing > 0:
        f = np.concatenate([np.stack([i, i + k, i + 1 + k], 1), np.stack([i, i + 1 + k, i + 1], 1)])
    else:
        f = np.concatenate([np.stack([i, i + 1, i + 1 + k], 1), np.stack([i, i + 1 + k, i + k], 1)])
    n2 = facing * line.normal(s)
    n = np.concatenate([n2, np.zeros((k, 1))], 1)
    uv = np.concatenate([np.stack([s, np.full(k, z0)], 1), np.stack([s, np.full(k, z1)], 1)])
    return Part(v, f, np.concatenate([n, n]), uv, material)


def car_parts(cfg: SynthConfig, rng: np.random.Generator) -> tuple[list[Part], tuple[float, float, float]]:
    """A car in its own frame (x forward, y left, z up, origin on the road below its centre)."""
    sc = cfg.scene
    L, W, H = (float(uniform(rng, r)) for r in (sc.car_length, sc.car_width, sc.car_height))
    wr = sc.wheel_radius
    tint = _pick(rng, sc.car_tints, "car_tints")
    I = np.eye(3)
    clearance = sc.car_clearance
    belt = clearance + sc.car_belt * (H - clearance)
    body = box(np.array([-L / 2, -W / 2, clearance]), I, (L, W, belt - clearance), "paint", tint)
    c0, c1 = sc.car_cabin[0] * L, sc.car_cabin[1] * L
    inset = sc.car_cabin_inset * W
    cabin = box(np.array([c0, -W / 2 + inset, belt]), I, (c1 - c0, W - 2 * inset, H - belt), "glass",
                _tint(sc.glass_tint, "glass_tint"))
    wheels = []
    axle = L / 2 - sc.axle_inset * wr
    for x in (-axle, axle):
        for side in (-1.0, 1.0):
            # Disc just outside the body side so the visible tyre is not coplanar with it.
            y0 = side * (W / 2 + GAP)
            wheels.append(cylinder(np.array([x, y0 - side * sc.tyre_width, wr]), np.array([0.0, side, 0.0]),
                                   wr, sc.tyre_width, sc.cylinder_segments, "rubber"))
    return [body, cabin, concat(wheels)], (L, W, H)


def _building(cfg: SynthConfig, rng: np.random.Generator, line: Centreline, s0: float, s1: float,
              side: float, d_front: float) -> list[Part]:
    """Facade with recessed windows and a door, cornice, roof, between arc lengths s0..s1."""
    sc = cfg.scene
    # Facade line: chord of the offset curve, pushed outwards so it never intrudes on the street.
    pa, pb = line.offset(s0, side * d_front), line.offset(s1, side * d_front)
    out_dir = np.append(side * line.normal(0.5 * (s0 + s1)), 0.0)
    ex = pb - pa
    if mm(np.cross(out_dir, UP), ex) < 0:
        pa, pb, ex = pb, pa, -ex
    L = float(norm(ex))
    R = frame_from_x(ex)
    ey = R[:, 1]
    if mm(ey, out_dir) < 0:
        raise AssertionError("facade frame does not face the street")
    ss = np.linspace(s0, s1, FACADE_SAMPLES)
    q = line.offset(ss, side * d_front * np.ones_like(ss))
    push = max(0.0, float(np.max(mm(q - pa, ey))))
    origin = pa + push * ey
    H = float(uniform(rng, sc.building_height))
    D = float(uniform(rng, sc.building_depth))
    fh0 = float(uniform(rng, sc.floor_height))
    floors = max(1, int(round(H / fh0)))
    fh = H / floors
    ww = float(uniform(rng, sc.window_width))
    wh = min(float(uniform(rng, sc.window_height)), fh - sc.sill_height - sc.relief_depth)
    cols = max(1, int((L - sc.pier_min) // (ww + sc.pier_min)))
    pier = (L - cols * ww) / (cols + 1)
    r = sc.relief_depth
    wall = tx.WALLS[int(rng.integers(len(tx.WALLS)))]
    tint = _pick(rng, sc.wall_tints, "wall_tints")
    glass_tint = _tint(sc.glass_tint, "glass_tint")
    door_col = int(rng.integers(cols))

    def at(x: float, y: float, z: float) -> np.ndarray:
        return origin + mm(R, np.array([x, y, z]))

    walls: list[Part] = []
    glass: list[Part] = []
    doors: list[Part] = []
    walls.append(box(at(0.0, r, 0.0), R, (L, D, H), wall, tint, front=False))
    for j in range(cols + 1):
        walls.append(box(at(j * (pier + ww), 0.0, 0.0), R, (pier, r, H), wall, tint))
    for j in range(cols):
        x0 = j * (pier + ww) + pier
        openings = []
        for f in range(floors):
            if f == 0 and j == door_col:
                openings.append((0.0, min(sc.door_height, fh - sc.relief_depth), "door"))
            else:
                z0 = f * fh + sc.sill_height
                openings.append((z0, z0 + wh, "glass"))
        z = 0.0
        for z0, z1, kind in openings:
            if z0 > z:
                walls.append(box(at(x0, 0.0, z), R, (ww, r, z0 - z), wall, tint))
            pane = quad(at(x0, r, z0), R[:, 0], R[:, 2], ww, z1 - z0,
                        "glass" if kind == "glass" else "wood", glass_tint if kind == "glass" else tint)
            (glass if kind == "glass" else doors).append(pane)
            z = z1
        if H > z:
            walls.append(box(at(x0, 0.0, z), R, (ww, r, H - z), wall, tint))
    c = sc.cornice
    walls.append(box(at(-c, -c, H), R, (L + 2 * c, r + c, c), wall, tint))
    roof = quad(at(0.0, r, H), R[:, 0], R[:, 1], L, D, "roof")
    parts = [concat(walls), roof]
    if glass:
        parts.append(concat(glass))
    if doors:
        parts.append(concat(doors))
    return parts


def _fence(cfg: SynthConfig, rng: np.random.Generator, line: Centreline, s0: float, s1: float,
           side: float, d: float) -> list[Part]:
    """Slatted fence along the yard front: posts every fence_post_spacing, two rails, slats."""
    sc = cfg.scene
    h = float(uniform(rng, sc.fence_height))
    z0 = sc.curb_height
    n_panels = max(1, int(np.ceil((s1 - s0) / sc.fence_post_spacing)))
    ss = np.linspace(s0, s1, n_panels + 1)
    parts: list[Part] = []
    tint = _tint(list(uniform(rng, sc.fence_tint, 3)), "fence_tint")
    post = 2.0 * sc.slat_width
    for a, b in zip(ss[:-1], ss[1:]):
        pa, pb = line.offset(a, side * d, z0), line.offset(b, side * d, z0)
        ex = pb - pa
        L = float(norm(ex))
        R = frame_from_x(ex)
        parts.append(box(pa - 0.5 * post * (R[:, 0] + R[:, 1]), R, (post, post, h + 0.1), "wood", tint))
        for zr in sc.fence_rails:
            parts.append(box(pa + zr * h * UP + sc.slat_depth * R[:, 1], R, (L, sc.slat_depth, sc.rail_height),
                             "wood", tint))
        pitch = sc.slat_width + sc.slat_gap
        x = 0.5 * post + sc.slat_gap
        while x + sc.slat_width <= L - 0.5 * post:
            parts.append(box(pa + x * R[:, 0], R, (sc.slat_width, sc.slat_depth, h), "wood", tint))
            x += pitch
    return [concat(parts)]


def build_scene(cfg: SynthConfig, line: Centreline, s_start: float, s_end: float, frames: int,
                seed: int) -> Scene:
    """Build the street between arc lengths s_start..s_end (m) for a ``frames``-long sequence."""
    sc = cfg.scene
    if sc.lanes < 1:
        raise InputError(f"synth.scene.lanes must be >= 1, got {sc.lanes}")
    if cfg.moving_cars > 0 and sc.lanes < 2:
        raise InputError("synth.moving_cars needs synth.scene.lanes >= 2 (they use the oncoming lane)")

    def gen(stream: int) -> np.random.Generator:
        return np.random.default_rng([seed, stream])

    rng_tex, rng_layout, rng_light, rng_moving = gen(11), gen(12), gen(13), gen(14)
    strength = cfg.texture_strength
    if len(sc.brick_size) != 2:
        raise InputError(f"synth.scene.brick_size must be [length, height], got {sc.brick_size}")
    if sc.texture_px % 4:
        raise InputError(f"synth.scene.texture_px must be a multiple of 4, got {sc.texture_px}")
    textures = tx.materials(rng_tex, sc.texture_px, strength, sc.texture_tile,
                            (sc.brick_size[0], sc.brick_size[1]), sc.panel_size, sc.paving_slab)
    tiles = {name: (sc.texture_tile, sc.texture_tile) for name in textures}
    lanes_half = sc.lanes * sc.lane_width / 2.0
    road_half = lanes_half + sc.parking_width
    lane_lines = [lane_centre(cfg, k) + sc.lane_width / 2.0 for k in range(sc.lanes - 1)]
    # Width a multiple of 4 pixels: OpenGL's default unpack alignment reads RGB rows in 4 bytes.
    width_px = 4 * max(1, int(round(2 * road_half / sc.road_texel / 4)))
    length_px = max(4, int(round(sc.dash_period / sc.road_texel)))
    textures[ROAD] = tx.road(rng_tex, width_px, length_px, strength, 2 * road_half / width_px, road_half,
                             lane_lines, [-lanes_half, lanes_half], sc.line_width, sc.dash_length)
    tiles[ROAD] = (2 * road_half, sc.dash_period)

    s = np.arange(s_start, s_end + sc.strip_step, sc.strip_step)
    static: list[Part] = []
    counts = {k: 0 for k in ("buildings", "parked_cars", "fences", "poles", "trees", "bushes")}
    road = _strip(line, s, -road_half, road_half, 0.0, ROAD, uv_mode="road")
    road.uv[:, 0] += road_half
    static.append(road)
    for side in (-1.0, 1.0):
        sw = float(uniform(rng_layout, sc.sidewalk_width))
        d_curb = road_half + sc.curb_width
        d_sw = d_curb + sw
        lo, hi = (road_half, d_curb) if side > 0 else (-d_curb, -road_half)
        static.append(_strip(line, s, lo, hi, sc.curb_height, "concrete"))
        static.append(_wall_strip(line, s, side * road_half, 0.0, sc.curb_height, -side, "concrete"))
        lo, hi = (d_curb, d_sw) if side > 0 else (-d_sw, -d_curb)
        static.append(_strip(line, s, lo, hi, sc.curb_height, "paving"))
        lo, hi = (d_sw, d_sw + sc.yard_depth) if side > 0 else (-d_sw - sc.yard_depth, -d_sw)
        static.append(_strip(line, s, lo, hi, sc.curb_height, "grass"))

        # Buildings, each with its yard: fence along the sidewalk, bushes.
        pos = s_start + float(uniform(rng_layout, sc.building_gap))
        while True:
            length = float(uniform(rng_layout, sc.building_length))
            if pos + length > s_end:
                break
            setback = float(uniform(rng_layout, sc.setback))
            static.extend(_building(cfg, rng_layout, line, pos, pos + length, side, d_sw + setback))
            counts["buildings"] += 1
            if rng_layout.random() < sc.fence_prob and setback > 4 * sc.slat_width:
                static.extend(_fence(cfg, rng_layout, line, pos, pos + length, side, d_sw + 2 * sc.slat_width))
                counts["fences"] += 1
            r_max = sc.bush_radius[1]
            if rng_layout.random() < sc.bush_prob and setback > 2 * r_max + 0.5:
                for _ in range(int(rng_layout.integers(1, 4))):
                    r = float(uniform(rng_layout, sc.bush_radius))
                    sb = float(rng_layout.uniform(pos + r, pos + length - r))
                    db = float(rng_layout.uniform(d_sw + 0.3 + r, d_sw + setback - r - 0.1))
                    static.append(blob(rng_layout, line.offset(sb, side * db, sc.curb_height + 0.6 * r),
                                       (r, r, 0.8 * r), sc.blob_roughness, sc.blob_subdivisions, "leaves"))
                    counts["bushes"] += 1
            pos += length + float(uniform(rng_layout, sc.building_gap))

        # Parked cars in the parking strip.
        d_park = side * (lanes_half + sc.parking_width / 2.0)
        pos = s_start + float(uniform(rng_layout, sc.car_spacing))
        while pos < s_end:
            parts, (L, W, H) = car_parts(cfg, rng_layout)
            sc_ = pos + L / 2.0
            if sc_ + L / 2.0 > s_end:
                break
            T = np.eye(4)
            T[:3, :3] = frame_from_x(np.append(-side * line.tangent(sc_), 0.0))
            T[:3, 3] = line.offset(sc_, d_park)
            static.extend(p.transformed(T) for p in parts)
            counts["parked_cars"] += 1
            pos += L + float(uniform(rng_layout, sc.car_spacing))

        # Street-light poles near the curb, arm over the road.
        d_pole = side * (d_curb + sc.pole_curb_offset)
        pole_tint = _tint(sc.pole_tint, "pole_tint")
        arm_len, arm_h = sc.pole_arm
        pos = s_start + float(uniform(rng_layout, sc.pole_spacing))
        while pos < s_end:
            h = float(uniform(rng_layout, sc.pole_height))
            base = line.offset(pos, d_pole, sc.curb_height)
            static.append(cylinder(base, UP, sc.pole_radius, h, sc.cylinder_segments, "concrete", pole_tint))
            toward = np.append(-side * line.normal(pos), 0.0)
            R = frame_from_x(toward)
            static.append(box(base + (h - arm_h) * UP - sc.pole_radius * R[:, 1], R,
                              (arm_len, 2 * sc.pole_radius, arm_h), "concrete", pole_tint))
            counts["poles"] += 1
            pos += float(uniform(rng_layout, sc.pole_spacing))

        # Trees on the outer part of the sidewalk.
        pos = s_start + float(uniform(rng_layout, sc.tree_spacing))
        while pos < s_end:
            th = float(uniform(rng_layout, sc.trunk_height))
            tr = float(uniform(rng_layout, sc.trunk_radius))
            cr = float(uniform(rng_layout, sc.crown_radius))
            base = line.offset(pos, side * (d_sw - min(sc.tree_edge_offset, sw / 3.0)), sc.curb_height)
            static.append(cylinder(base, UP, tr, th + 0.5 * cr, sc.cylinder_segments, "bark"))
            static.append(blob(rng_layout, base + (th + 0.8 * cr) * UP, (cr, cr, 0.9 * cr),
                               sc.blob_roughness, sc.blob_subdivisions, "leaves"))
            counts["trees"] += 1
            pos += float(uniform(rng_layout, sc.tree_spacing))

    # Moving cars: oncoming lane (leftmost), driving towards and past the ego vehicle.
    moving: list[MovingCar] = []
    d_on = lane_centre(cfg, sc.lanes - 1)
    for _ in range(cfg.moving_cars):
        parts, size = car_parts(cfg, rng_moving)
        start = float(uniform(rng_moving, sc.moving_car_start))
        speed = float(uniform(rng_moving, sc.moving_car_speed))
        poses = np.tile(np.eye(4), (frames, 1, 1))
        for i in range(frames):
            sc_ = start - speed * i
            poses[i, :3, :3] = frame_from_x(np.append(-line.tangent(sc_), 0.0))
            poses[i, :3, 3] = line.offset(sc_, d_on)
        moving.append(MovingCar(parts, poses, size))

    el = np.deg2rad(float(uniform(rng_light, cfg.lighting.sun_elevation)))
    az = rng_light.uniform(0.0, 2.0 * np.pi)
    sun = -np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    sky = np.clip(np.asarray(cfg.lighting.sky_rgb) + rng_light.uniform(-1, 1, 3) * cfg.lighting.sky_jitter, 0, 1)
    lighting = Lighting(sun, float(uniform(rng_light, cfg.lighting.sun_intensity)),
                        float(uniform(rng_light, cfg.lighting.ambient)), sky)
    counts["moving_cars"] = len(moving)
    return Scene(static=static, moving=moving, textures=textures, tiles=tiles, lighting=lighting, layout=counts)


def truth_mesh(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The static scene as one mesh in G: vertices (N, 3) m, faces (M, 3), colours (N, 3) uint8.

    Vertex colour = the material's mean texture colour times the part's tint (sRGB).
    Moving cars are not included (they have no single static pose).
    """
    verts, faces, cols = [], [], []
    off = 0
    for p in scene.static:
        verts.append(p.vertices)
        faces.append(p.faces + off)
        c = scene.mean_colour(p.material) * np.asarray(p.tint)
        cols.append(np.tile(np.round(np.clip(c, 0, 1) * 255), (len(p.vertices), 1)))
        off += len(p.vertices)
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(cols).astype(np.uint8)
