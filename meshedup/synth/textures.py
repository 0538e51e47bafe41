"""Procedural, tileable texture images (sRGB uint8) for the synthetic street.

Every texture is periodic (it tiles without seams) because noise is made by filtering white
noise in the Fourier domain. Some materials are rich in texture (brick, paving, grass, leaves,
bark) and some are deliberately weak (plaster, car paint, distant asphalt) so that stereo
matching fails where it fails on real streets. ``strength`` scales every texture's contrast
around its mean (0 gives flat colours).

Scales: a square texture of ``px`` pixels covers ``tile`` metres of surface; the road texture
is laid out across the road and along one dash period (see :func:`road`).
"""

from __future__ import annotations

import numpy as np

Texture = np.ndarray
"""(H, W, 3) uint8 sRGB image."""


def fbm(rng: np.random.Generator, shape: tuple[int, int], beta: float, lowcut: float = 1.0) -> np.ndarray:
    """Periodic 1/f^beta noise, (H, W) float64 with zero mean and unit standard deviation.

    Args:
        beta: spectral slope (0 = white, 2 = smooth clouds).
        lowcut: frequencies below this (cycles per image) are removed.
    """
    h, w = shape
    white = rng.standard_normal((h, w))
    fy = np.fft.fftfreq(h) * h
    fx = np.fft.rfftfreq(w) * w
    f = np.hypot(fy[:, None], fx[None, :])
    amp = np.where(f >= lowcut, np.maximum(f, 1e-9) ** (-beta / 2.0), 0.0)
    out = np.fft.irfft2(np.fft.rfft2(white) * amp, s=(h, w))
    std = out.std()
    return (out - out.mean()) / (std if std > 0 else 1.0)


def _finish(rgb: np.ndarray, strength: float) -> Texture:
    """Scale contrast about the per-channel mean by ``strength``; clip; uint8."""
    mean = rgb.reshape(-1, 3).mean(axis=0)
    out = mean + strength * (rgb - mean)
    return np.clip(np.round(out * 255.0), 0, 255).astype(np.uint8)


def _colour(base: tuple[float, float, float], shade: np.ndarray) -> np.ndarray:
    """Base colour (0..1) modulated by a (H, W) shade field -> (H, W, 3)."""
    return np.asarray(base, dtype=np.float64)[None, None, :] * shade[..., None]


def plaster(rng: np.random.Generator, px: int, strength: float) -> Texture:
    """Weak texture: near-uniform light render with faint blotches (stereo's hard case)."""
    shade = 1.0 + 0.03 * fbm(rng, (px, px), 2.0) + 0.01 * fbm(rng, (px, px), 0.0)
    return _finish(_colour((0.86, 0.84, 0.80), shade), strength)


def brick(rng: np.random.Generator, px: int, strength: float, tile: float,
          size: tuple[float, float] = (0.25, 0.075)) -> Texture:
    """Rich texture: running-bond bricks of ``size`` (length, height) m with mortar joints."""
    rows = max(1, int(round(tile / size[1])))
    cols = max(1, int(round(tile / size[0])))
    y, x = np.mgrid[0:px, 0:px] / px
    r = np.floor(y * rows).astype(int)
    xs = x * cols + 0.5 * (r % 2)
    c = np.floor(xs).astype(int) % cols
    per_brick = rng.normal(0.0, 0.12, (rows, cols))[r, c]
    fy, fx = (y * rows) % 1.0, xs % 1.0
    mortar = (fy < 0.15) | (fx < 0.05)
    shade = 1.0 + per_brick + 0.06 * fbm(rng, (px, px), 1.0)
    rgb = _colour((0.62, 0.30, 0.22), shade)
    rgb[mortar] = np.array([0.75, 0.73, 0.68]) * (1.0 + 0.05 * rng.standard_normal(int(mortar.sum())))[:, None]
    return _finish(rgb, strength)


def panels(rng: np.random.Generator, px: int, strength: float, tile: float, size: float = 1.5) -> Texture:
    """Medium texture: square concrete panels of side ``size`` m with dark joints and stains."""
    n = max(1, int(round(tile / size)))
    y, x = np.mgrid[0:px, 0:px] / px
    joint = ((y * n) % 1.0 < 0.012 * tile) | ((x * n) % 1.0 < 0.012 * tile)
    shade = 1.0 + 0.07 * fbm(rng, (px, px), 2.2) + 0.03 * fbm(rng, (px, px), 0.5)
    shade = np.where(joint, 0.6, shade)
    return _finish(_colour((0.70, 0.70, 0.68), shade), strength)


def glass(rng: np.random.Generator, px: int, strength: float) -> Texture:
    """Dark window glass with a vertical sky-reflection gradient and smudges."""
    y = np.linspace(1.0, 0.0, px)[:, None] * np.ones((1, px))
    shade = 0.7 + 0.6 * y + 0.15 * fbm(rng, (px, px), 2.5)
    return _finish(_colour((0.16, 0.20, 0.26), shade), strength)


def wood(rng: np.random.Generator, px: int, strength: float) -> Texture:
    """Wood with vertical grain (doors, fence slats)."""
    grain = fbm(rng, (px // 8, px), 1.5)
    grain = np.repeat(grain, 8, axis=0)[:px]
    shade = 1.0 + 0.12 * grain.T + 0.04 * fbm(rng, (px, px), 0.0)
    return _finish(_colour((0.55, 0.40, 0.26), shade), strength)


def roof(rng: np.random.Generator, px: int, strength: float) -> Texture:
    """Dark roofing felt."""
    shade = 1.0 + 0.10 * fbm(rng, (px, px), 1.0)
    return _finish(_colour((0.30, 0.29, 0.30), shade), strength)


def paving(rng: np.random.Generator, px: int, strength: float, tile: float, size: float = 0.3) -> Texture:
    """Sidewalk: square slabs of side ``size`` m with joints and per-slab shade."""
    n = max(1, int(round(tile / size)))
    y, x = np.mgrid[0:px, 0:px] / px
    r, c = np.floor(y * n).astype(int), np.floor(x * n).astype(int)
    slab = rng.normal(0.0, 0.06, (n, n))[r, c]
    joint = ((y * n) % 1.0 < 0.05) | ((x * n) % 1.0 < 0.05)
    shade = 1.0 + slab + 0.07 * fbm(rng, (px, px), 0.8)
    shade = np.where(joint, 0.65, shade)
    return _finish(_colour((0.66, 0.64, 0.62), shade), strength)


def concrete(rng: np.random.Generator, px: int, strength: float) -> Texture:
    """Curb stones and poles: light grey with fine noise."""
    shade = 1.0 + 0.06 * fbm(rng, (px, px), 1.0)
    return _finish(_colour((0.70, 0.70, 0.70), shade), strength)


def grass(rng: np.random.Generator, px: int, strength: float) -> Texture:
    """Rich texture: lawn with patches and fine blades."""
    shade = 1.0 + 0.18 * fbm(rng, (px, px), 1.8) + 0.15 * fbm(rng, (px, px), 0.2)
    rgb = _colour((0.30, 0.45, 0.18), shade)
    rgb[..., 0] += 0.04 * fbm(rng, (px, px), 2.0)
    return _finish(rgb, strength)


def leaves(rng: np.random.Generator, px: int, strength: float) -> Texture:
    """Rich texture: tree crowns and bushes, high-contrast foliage blotches."""
    blobs = fbm(rng, (px, px), 1.2)
    shade = np.where(blobs > 0.3, 1.25, 0.75) + 0.15 * fbm(rng, (px, px), 0.0)
    return _finish(_colour((0.22, 0.38, 0.14), shade), strength)


def bark(rng: np.random.Generator, px: int, strength: float) -> Texture:
    """Tree bark: dark brown, vertical furrows."""
    furrow = np.repeat(fbm(rng, (px // 16, px), 1.0), 16, axis=0)[:px]
    shade = 1.0 + 0.2 * furrow + 0.08 * fbm(rng, (px, px), 0.5)
    return _finish(_colour((0.33, 0.25, 0.18), shade), strength)


def paint(rng: np.random.Generator, px: int, strength: float) -> Texture:
    """Weak texture: car paint, almost uniform (tinted per car)."""
    shade = 1.0 + 0.01 * fbm(rng, (px, px), 2.0)
    return _finish(_colour((0.92, 0.92, 0.92), shade), strength)


def rubber(rng: np.random.Generator, px: int, strength: float) -> Texture:
    """Tyres: near black."""
    shade = 1.0 + 0.1 * fbm(rng, (px, px), 0.5)
    return _finish(_colour((0.08, 0.08, 0.08), shade), strength)


def road(rng: np.random.Generator, width_px: int, length_px: int, strength: float, texel: float,
         half_width: float, lane_lines: list[float], edge_lines: list[float], line_width: float,
         dash_length: float) -> Texture:
    """Asphalt with lane markings, (length_px, width_px, 3).

    Columns run across the road (lateral position d = -half_width .. +half_width metres, left
    positive), rows along one dash period. ``lane_lines`` are dashed (dash at the start of the
    period, ``dash_length`` m long), ``edge_lines`` solid; positions are lateral offsets in m.
    """
    shade = 1.0 + 0.10 * fbm(rng, (length_px, width_px), 0.3) + 0.05 * fbm(rng, (length_px, width_px), 2.0)
    rgb = _colour((0.33, 0.33, 0.34), shade)
    d = (np.arange(width_px) + 0.5) * texel - half_width
    along = (np.arange(length_px) + 0.5) * texel
    paint_rgb = np.array([0.88, 0.88, 0.86])
    wear = 1.0 + 0.05 * fbm(rng, (length_px, width_px), 1.0)
    for pos, dashed in [(p, True) for p in lane_lines] + [(p, False) for p in edge_lines]:
        cols = np.abs(d - pos) <= line_width / 2.0
        rows = along < dash_length if dashed else np.ones(length_px, dtype=bool)
        mask = rows[:, None] & cols[None, :]
        rgb[mask] = paint_rgb * wear[mask][:, None]
    return _finish(rgb, strength)


def materials(rng: np.random.Generator, px: int, strength: float, tile: float,
              brick_size: tuple[float, float], panel_size: float, paving_slab: float) -> dict[str, Texture]:
    """Every square tiling material by name, (px, px, 3) uint8, drawn in a fixed order from ``rng``.

    ``tile`` is the surface side (m) one image covers; sizes of bricks, panels, slabs in m.
    """
    return {
        "plaster": plaster(rng, px, strength),
        "brick": brick(rng, px, strength, tile, brick_size),
        "panels": panels(rng, px, strength, tile, panel_size),
        "glass": glass(rng, px, strength),
        "wood": wood(rng, px, strength),
        "roof": roof(rng, px, strength),
        "paving": paving(rng, px, strength, tile, paving_slab),
        "concrete": concrete(rng, px, strength),
        "grass": grass(rng, px, strength),
        "leaves": leaves(rng, px, strength),
        "bark": bark(rng, px, strength),
        "paint": paint(rng, px, strength),
        "rubber": rubber(rng, px, strength),
    }


WALLS = ("plaster", "brick", "panels")
"""Facade materials a building chooses from."""
