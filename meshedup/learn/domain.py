"""Where a model may correct: only in the domain it was trained in.

A model's *domain* is what its training sequences were: ``synthetic`` streets or ``real``
camera data (KITTI odometry, KITTI raw, a user's rig). Both are recorded: every feature store
names its source (``source.source`` in its attributes, :data:`SOURCE_DOMAIN`) and every
``model.pt`` its training sequences and the ``data`` settings that say where each came from.

Out of its domain a model abstains (:class:`OutOfDomain`): nothing learnt is applied — the
camera surface stays as it is (Δ* = 0 there) and holes get the model's prior's fill without
its learnt offset (the offset is a number learnt from the training domain too); without a
prior, holes stay holes. The synthetic default's models on a real drive therefore leave its
measured surface alone instead of applying a correction learnt for the synthetic stereo
(measured: they lowered camera-surface δ1 on three of four real sequences, docs/kitti.md).
This is a rule on recorded provenance, not a test on the pixels: a learnt out-of-distribution
score (Mahalanobis distance of the encoder's features) separated real frames from unseen
synthetic ones for two of the three default models only (docs/kitti.md, "Out of the training
domain").

Within its domain, a model's learnt **offset** (the training sequences' checked median
camera-surface Δgt, :mod:`meshedup.depth.shift`: mostly the stereo's rectification error) is a
property of the camera calibration it was learnt on, and is applied only to frames of one of
those calibrations (:func:`for_calibration`). A calibration is recognised by the rectified
intrinsics of image_2 at the model's training scale (a feature store's ``K`` there; KITTI
calibrates again each recording day, with other rectified intrinsics). On frames of another
calibration (another KITTI day, a user's rig) the offset is withheld: the network's correction is
applied as learnt, without the constant, and the one-number references the evaluation scores
beside it drop it too. Measured: the offset learnt on the 2011-09-26 drives lowered odometry
04's (2011-09-30) camera-surface δ1 where the model shipped its prior (docs/kitti.md).

Example::

    p = for_calibration(Predictor.load(pt), store_calibration(features_zarr, scale))
    p = for_domain(p, store_domain(features_zarr))
    delta = p.predict(frames, channels)   # 0 on the surface if the domains differ
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from meshedup.core import store
from meshedup.core.config import SOURCES

REAL = "real"
"""The domain of camera data that did not come from the synthetic generator (``meshedup correct``)."""

SOURCE_DOMAIN = {src: "synthetic" if src == "synthetic" else REAL for src in SOURCES}
"""``data.source`` values (:data:`meshedup.core.config.SOURCES`, also a feature store's
``source.source``) -> domain: every source but the generator is real camera data."""


def model_domains(meta: Mapping[str, Any]) -> frozenset[str] | None:
    """The domains of a model's training sequences, from its ``model.pt`` entries
    (``train_sequences`` and ``params["data"]``: a sequence's ``data.inputs`` source, else
    ``data.source``); None when the model does not record them."""
    data = (meta.get("params") or {}).get("data") or {}
    seqs = [Path(str(s)).name.removesuffix(".zarr") for s in meta.get("train_sequences") or []]
    if not data or not seqs:
        return None
    inputs = data.get("inputs") or {}
    sources = [(inputs.get(s) or {}).get("source") or data.get("source") for s in seqs]
    if any(src not in SOURCE_DOMAIN for src in sources):
        return None
    return frozenset(SOURCE_DOMAIN[src] for src in sources)


def store_domain(features_store: Path) -> str | None:
    """The domain of a feature store's frames (its ``source.source`` attribute), or None when
    the store does not say (a store written by hand)."""
    src = store.open_group(Path(features_store)).attrs.get("source")
    return SOURCE_DOMAIN.get(src.get("source")) if isinstance(src, dict) else None


CALIBRATION_RTOL = 1e-6
"""Two intrinsics matrices are one calibration when every entry agrees to this relative
tolerance (both are computed from a calibration file's numbers by the same code)."""


def store_calibration(features_store: Path, scale: float) -> np.ndarray | None:
    """The rectified intrinsics ``K`` (3 x 3) of a feature store's frames at ``scale`` (the render
    stage's ``K`` of that scale group), or None when the store has no such group or ``K``."""
    root = store.open_group(Path(features_store))
    grp = store.scale_group(scale)
    if grp not in root.group_keys():
        return None
    K = root[grp].attrs.get("K")
    return None if K is None else np.asarray(K, np.float64).reshape(3, 3)


def store_calibrations(feature_stores: Sequence[Path], scale: float) -> list[list[list[float]]]:
    """The distinct calibrations (:func:`store_calibration` at ``scale``) of training stores, as
    ``model.pt``'s ``calibrations`` entry (nested lists, in the stores' order)."""
    out: list[np.ndarray] = []
    for path in feature_stores:
        K = store_calibration(path, scale)
        if K is not None and not any(np.allclose(K, k, rtol=CALIBRATION_RTOL, atol=0) for k in out):
            out.append(K)
    return [k.tolist() for k in out]


def offset_carries(meta: Mapping[str, Any], K: np.ndarray | None) -> bool:
    """Whether a model's learnt offset applies to frames of intrinsics ``K`` at its training
    scale: ``K`` is one of its ``calibrations`` (unknown ``K``, or a model that does not record
    them: True, nothing is withheld)."""
    cals = meta.get("calibrations")
    if K is None or not cals:
        return True
    return any(np.allclose(np.asarray(K, np.float64), np.asarray(c, np.float64), rtol=CALIBRATION_RTOL, atol=0)
               for c in cals)


def without_offset(predictor: Any, why: str) -> Any:
    """A :class:`meshedup.learn.predict.Predictor` (and its networks of other scales) with its
    learnt offset set to 0: the prior's surface unshifted and its fill from the unshifted surface,
    ``meta["surface_offset"]`` 0 at every scale (so the one-number references scored beside it
    drop the offset too), and ``meta["offset_withheld"] = why``."""
    prior = predictor.prior
    meta = dict(predictor.meta, offset_withheld=why,
                surface_offset={k: 0.0 for k in (predictor.meta.get("surface_offset") or {})})
    return replace(predictor, prior=None if prior is None else replace(prior, offset=0.0), meta=meta,
                   nets={k: without_offset(v, why) for k, v in predictor.nets.items()}, _prior_memo=None)


def for_calibration(predictor: Any, K: np.ndarray | None) -> Any:
    """``predictor`` as it applies to frames of rectified intrinsics ``K`` (at its training
    scale): itself when :func:`offset_carries` (or its offset is already withheld), else
    :func:`without_offset`."""
    meta = getattr(predictor, "meta", None) or {}
    if meta.get("offset_withheld") or offset_carries(meta, K):
        return predictor
    fx = ", ".join(f"{c[0][0]:.4g}" for c in meta["calibrations"])
    return without_offset(predictor, f"learnt on calibrations of focal length {fx} px at scale "
                          f"{float(predictor.scale):g}, applied to frames of {float(np.asarray(K)[0, 0]):.4g} px: "
                          "the learnt offset is not applied (nor by the one-number references)")


class OutOfDomain:
    """A predictor applied outside its training domain: the same network and outputs
    (``raw``, ``scale`` of :meth:`predict_all`), but it abstains everywhere (``applied`` all
    False, :meth:`gate_at` None): Δ* is 0 on the camera surface and, in holes, the prior's
    fill without its learnt offset. Everything else is the wrapped predictor's."""

    def __init__(self, inner: Any, domains: frozenset[str], domain: str) -> None:
        self.inner, self.domains, self.domain = inner, domains, domain

    def __getattr__(self, name: str) -> Any:
        return getattr(self.__dict__["inner"], name)

    def gate_at(self, scale: float | None) -> float | None:
        return None

    @property
    def gate_k(self) -> float | None:
        return None

    @property
    def abstains(self) -> str:
        """Why the model abstains, one line."""
        return (f"trained on {sorted(self.domains)} data, applied to {self.domain} data: "
                "nothing learnt is applied (surface kept, holes filled by the prior without its offset)")

    def predict(self, features: np.ndarray, channels: Sequence[str], disabled: Sequence[str] = (),
                scale: float | None = None, coarse: np.ndarray | None = None) -> np.ndarray:
        return self.predict_all(features, channels, disabled, scale, coarse).delta

    def predict_all(self, features: np.ndarray, channels: Sequence[str], disabled: Sequence[str] = (),
                    scale: float | None = None, coarse: np.ndarray | None = None) -> Any:
        pr = self.inner.predict_all(features, channels, disabled, scale, coarse)
        channels = list(channels)
        inv_c = np.asarray(features[:, channels.index("invdepth")], dtype=np.float32)
        net = self.inner.at(scale) if hasattr(self.inner, "at") else self.inner
        prior = getattr(net, "prior", None)
        delta = np.zeros_like(pr.delta)
        if prior is not None:
            guide = (np.asarray(features[:, [channels.index(c) for c in prior.guide_channels]], np.float32)
                     if prior.guide_channels else None)
            filled = replace(prior, offset=0.0).filled(inv_c, guide)
            delta = np.where(inv_c > 0, np.float32(0), inv_c - filled).astype(np.float32)
        return replace(pr, delta=delta, applied=np.zeros(pr.delta.shape, bool))


def for_domain(predictor: Any, domain: str | None) -> Any:
    """``predictor`` as it applies to frames of ``domain``: itself when the domain is one it
    was trained in (or either is unknown), else :class:`OutOfDomain`."""
    domains = model_domains(getattr(predictor, "meta", None) or {})
    if domain is None or domains is None or domain in domains:
        return predictor
    return OutOfDomain(predictor, domains, domain)
