"""The network's prior: a non-learnt filler whose output the network corrects (``model.prior``).

With ``model.prior: <filler>`` (a name of :data:`meshedup.depth.fillers.FILLERS`) or a
one-number reference (``shifted``, ``guided`` or ``guided_fill``, :mod:`meshedup.depth.shift`:
the camera surface shifted by ``offset``, the training sequences' checked median camera-surface
Δgt, filled, and for ``guided`` smoothed by a filter guided by the frame's colour, for
``guided_fill`` smoothed in the holes only):

- the network input gains two channels after the features, :data:`PRIOR_CHANNELS`:
  ``prior.invdepth`` (the camera inverse depth with its holes filled by the filler) and
  ``prior.hole`` (1 where the camera mesh has no surface, else 0);
- the network predicts the residual error ``r`` of the filled image, so the training target is
  ``filled - A/d_l = Δgt - offset`` with ``offset = A/d_c - filled`` (0 on surface pixels, the
  filler's Δ on holes), and the predicted error is ``Δ* = offset + r``. An output ``r = 0``
  gives exactly the filler, so "do nothing" is already as good as the strongest simple method
  and everything the network learns is a correction on top of it. With a one-number reference
  as the prior, a model that falls back or abstains (``train.fallback``, ``train.gate``) ships
  that reference, the strongest simple method on every synthetic and real fold.

With ``model.relative: true`` (needs a prior) the residual is *relative* to the filled inverse
depth: the network predicts ``s`` with ``r = filled * s`` (target ``(filled - A/d_l) / filled``),
so the same output changes a far surface as little, relatively, as a near one; δ1 is a relative
measure, an absolute residual is not.

With ``model.abstain`` another method than the prior (for example ``guided_fill`` under
``guided``): where the gate abstains, and in a model that falls back, Δ* is that method's Δ
instead of the prior's. The gate then asks whether the network's correction differs from the
abstaining method's by more than k times its expected error: in the network's units the
abstaining method is the output ``r0 = (offset0 - offset) / scale`` (:meth:`Prior.abstain_output`),
and the gate keeps ``r`` where ``|r - r0| > k b``, else ``r0``. With the default (the prior
itself) ``r0 = 0`` and everything is as without it.

``model.prior: none`` is the paper's formulation (input = features, output = Δ*).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from meshedup.core.channels import channels_of
from meshedup.core.config import LEARNT_REFERENCE_NAMES, ReferencesConfig
from meshedup.core.errors import InputError
from meshedup.depth.fillers import fill
from meshedup.depth.shift import learnt_reference

if TYPE_CHECKING:
    from meshedup.core.config import Params

PRIOR_CHANNELS: tuple[str, ...] = ("prior.invdepth", "prior.hole")
"""Input channels the prior adds, after the feature channels."""

GUIDE_CHANNELS: tuple[str, ...] = tuple(channels_of(["rgb"]))
"""Store channels the ``guided`` prior reads (its guide), whether or not the network sees them."""


@dataclass(frozen=True)
class Prior:
    """A network prior: the method, its settings, the inverse-depth scale and the residual mode.

    One object carries what the dataset, the predictor and the checkpoint need, so the settings
    travel together (``model.prior``, ``references``, ``data.A``, ``model.relative``; for a
    one-number reference also its ``offset``, A/m, and the far plane ``min_inv`` = A/zfar)."""

    filler: str
    references: ReferencesConfig
    A: float = 1.0
    relative: bool = False
    offset: float = 0.0
    min_inv: float = 0.0
    abstain: str | None = None
    """``model.abstain``: the method shipped where the gate abstains (None: this prior)."""

    @property
    def learnt(self) -> bool:
        """A one-number reference (its offset learnt from the training sequences)."""
        return self.filler in LEARNT_REFERENCE_NAMES

    @property
    def guide_channels(self) -> tuple[str, ...]:
        """Store channels :meth:`inputs` needs besides ``invdepth`` (a guided prior's colour)."""
        return GUIDE_CHANNELS if {self.filler, self.abstain} & {"guided", "guided_fill"} else ()

    @staticmethod
    def from_params(params: "Params", offset: float = 0.0) -> "Prior | None":
        """The prior of ``params`` (None for ``model.prior: none``, the paper's formulation);
        ``offset``: a one-number reference's surface offset (the caller learns it from the
        training stores, :func:`meshedup.depth.shift.surface_offset`)."""
        m = params.model
        if m.prior == "none":
            return None
        return Prior(m.prior, params.references, float(params.data.A), m.relative, float(offset),
                     float(params.data.A) / float(params.render.zfar),
                     None if m.abstain in ("prior", m.prior) else m.abstain)

    @staticmethod
    def from_checkpoint(ckpt: dict[str, Any]) -> "Prior | None":
        """The prior a ``model.pt`` was trained with (its ``prior``, ``references``, ``A``,
        ``relative``, ``prior_offset`` and ``far_invdepth`` entries; None for ``none`` or a
        model from before priors existed)."""
        name = str(ckpt.get("prior", "none"))
        if name == "none":
            return None
        if not ckpt.get("references"):  # the filler's settings are part of the model
            raise InputError(f"model trained with prior '{name}' but without its 'references' settings")
        try:
            refs = ReferencesConfig(**ckpt["references"])
        except TypeError as exc:  # a field added or removed since the model was trained
            raise InputError(f"model's 'references' settings do not match the schema ({exc}); "
                             "retrain it") from exc
        if name in LEARNT_REFERENCE_NAMES and (ckpt.get("prior_offset") is None
                                                or ckpt.get("far_invdepth") is None):
            raise InputError(f"model trained with prior '{name}' but without its 'prior_offset' "
                             "and 'far_invdepth'")
        return Prior(name, refs, float(ckpt.get("A", 1.0)), bool(ckpt.get("relative", False)),
                     float(ckpt.get("prior_offset") or 0.0), float(ckpt.get("far_invdepth") or 0.0),
                     ckpt.get("abstain") or None)

    def filled(self, inv_c: np.ndarray, guide: np.ndarray | None = None) -> np.ndarray:
        """``(N, H, W)`` camera inverse depth -> the prior's inverse depth (holes filled; for a
        one-number reference the surface shifted too); ``guide``: the :attr:`guide_channels`
        of the same frames, ``(N, 3, H, W)``."""
        return self._fill(self.filler, inv_c, guide)

    def _fill(self, method: str, inv_c: np.ndarray, guide: np.ndarray | None) -> np.ndarray:
        if method in LEARNT_REFERENCE_NAMES:
            return learnt_reference(method, inv_c, guide, self.offset, self.references,
                                    self.A, self.min_inv)
        return fill(method, inv_c, self.references, self.A)

    def abstain_output(self, inv_c: np.ndarray, guide: np.ndarray | None, offset: np.ndarray,
                       scale: np.ndarray) -> np.ndarray | None:
        """The abstaining method (``model.abstain``) as a network output: ``r0 = (offset0 -
        offset) / scale`` ``(N, H, W)``, with ``offset0 = inv_c - `` its filled inverse depth and
        ``offset``, ``scale`` those of :meth:`inputs` for the same frames; None when it is the
        prior itself (r0 = 0)."""
        if self.abstain is None:
            return None
        inv_c = np.asarray(inv_c, dtype=np.float32)
        offset0 = inv_c - self._fill(self.abstain, inv_c, guide)
        return ((offset0 - offset) / scale).astype(np.float32)

    def inputs(self, inv_c: np.ndarray, guide: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(N, H, W)`` camera inverse depth (and the guide, :meth:`filled`) -> prior channels
        ``(N, 2, H, W)``, ``offset`` and ``scale`` (both ``(N, H, W)``): Δ* = offset + scale *
        network output, where offset = ``inv_c - filled`` (the prior's Δ) and scale = ``filled``
        (relative; 1 where nothing could be filled) or 1 (absolute)."""
        inv_c = np.asarray(inv_c, dtype=np.float32)
        filled = self.filled(inv_c, guide)
        hole = (inv_c <= 0).astype(np.float32)
        scale = (np.where(filled > 0, filled, 1).astype(np.float32) if self.relative
                 else np.ones_like(filled))
        return np.stack([filled, hole], axis=1), (inv_c - filled).astype(np.float32), scale

    def checkpoint_entries(self) -> dict[str, Any]:
        """What ``model.pt`` records beside ``prior`` and ``references``: a one-number reference's
        offset and far plane, and ``model.abstain`` where it is not the prior."""
        entries = {"prior_offset": self.offset, "far_invdepth": self.min_inv} if self.learnt else {}
        return {**entries, "abstain": self.abstain} if self.abstain else entries


def input_channels(feature_channels: Sequence[str], prior: Prior | None) -> list[str]:
    """The network's input channels: the features' channels, then the prior's (if any)."""
    return list(feature_channels) + (list(PRIOR_CHANNELS) if prior is not None else [])
