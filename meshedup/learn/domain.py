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

Example::

    p = for_domain(Predictor.load(pt), store_domain(features_zarr))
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
