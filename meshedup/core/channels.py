"""Feature names: the contract between the renderer, the dataset and the evaluation.

A feature *group* (what ``data.features`` lists, what the ablation disables) expands to one or
more *channels* in the ``features`` array of a feature store (``data/features/<seq>.zarr``,
group ``s<scale>``), in this order. Units are in :data:`UNITS`. "No surface" is 0 in every
mesh channel, with ``valid`` (camera mesh) and ``laser_valid`` (laser mesh) masks saying which
pixels have one; ``rgb`` is the real image_2, defined at every pixel.
"""

from __future__ import annotations

from typing import Sequence

from meshedup.core.errors import InputError

FEATURES: dict[str, tuple[str, ...]] = {
    "rgb": ("rgb.R", "rgb.G", "rgb.B"),
    "mesh_rgb": ("mesh_rgb.R", "mesh_rgb.G", "mesh_rgb.B"),
    "invdepth": ("invdepth",),
    "area": ("area",),
    "normal": ("normal.X", "normal.Y", "normal.Z"),
    "edge_ratio": ("edge_ratio",),
    "view_angle": ("view_angle",),
}
"""Network input feature groups -> channel names."""

REFERENCE: tuple[str, ...] = ("laser_invdepth", "valid", "laser_valid")
"""Channels stored beside the features: laser-mesh inverse depth and the two masks."""

CHANNELS: tuple[str, ...] = tuple(c for cs in FEATURES.values() for c in cs) + REFERENCE
"""All channels of a feature store's ``features`` array, in order."""

UNITS: dict[str, str] = {
    "rgb": "1 (linear 0..1, from image_2)",
    "mesh_rgb": "1 (0..1, mesh vertex colour)",
    "invdepth": "A/m (A/d, d = camera z in metres)",
    "area": "m^2",
    "normal": "1 (unit face normal, camera frame: x right, y down, z forward)",
    "edge_ratio": "1 (longest / shortest edge, >= 1)",
    "view_angle": "rad (face normal vs direction from centroid to camera centre)",
    "laser_invdepth": "A/m",
    "valid": "1 (camera mesh surface present)",
    "laser_valid": "1 (laser mesh surface present)",
}

ID_CHANNELS: tuple[str, ...] = ("camera_id", "laser_id")
"""Channels of the int32 ``ids`` array: visible triangle index per mesh, -1 for none."""


def channels_of(groups: Sequence[str]) -> list[str]:
    """Expand feature groups to channel names; InputError naming an unknown group."""
    unknown = [g for g in groups if g not in FEATURES]
    if unknown:
        raise InputError(f"unknown feature name(s) {unknown}; known: {sorted(FEATURES)}")
    return [c for g in groups for c in FEATURES[g]]


def unit_of(channel: str) -> str:
    return UNITS.get(channel, UNITS.get(channel.split(".")[0], ""))
