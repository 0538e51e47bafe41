"""The network's prior: a non-learnt filler whose output the network corrects (``model.prior``).

With ``model.prior: <filler>`` (a name of :data:`meshedup.depth.fillers.FILLERS`):

- the network input gains two channels after the features, :data:`PRIOR_CHANNELS`:
  ``prior.invdepth`` (the camera inverse depth with its holes filled by the filler) and
  ``prior.hole`` (1 where the camera mesh has no surface, else 0);
- the network predicts the residual error ``r`` of the filled image, so the training target is
  ``filled - A/d_l = Δgt - offset`` with ``offset = A/d_c - filled`` (0 on surface pixels, the
  filler's Δ on holes), and the predicted error is ``Δ* = offset + r``. An output ``r = 0``
  gives exactly the filler, so "do nothing" is already as good as the strongest simple method
  and everything the network learns is a correction on top of it.

With ``model.relative: true`` (needs a prior) the residual is *relative* to the filled inverse
depth: the network predicts ``s`` with ``r = filled * s`` (target ``(filled - A/d_l) / filled``),
so the same output changes a far surface as little, relatively, as a near one; δ1 is a relative
measure, an absolute residual is not.

``model.prior: none`` is the paper's formulation (input = features, output = Δ*).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from meshedup.core.config import ReferencesConfig
from meshedup.core.errors import InputError
from meshedup.depth.fillers import fill

if TYPE_CHECKING:
    from meshedup.core.config import Params

PRIOR_CHANNELS: tuple[str, ...] = ("prior.invdepth", "prior.hole")
"""Input channels the prior adds, after the feature channels."""


@dataclass(frozen=True)
class Prior:
    """A network prior: the filler, its settings, the inverse-depth scale and the residual mode.

    One object carries what the dataset, the predictor and the checkpoint need, so the settings
    travel together (``model.prior``, ``references``, ``data.A``, ``model.relative``)."""

    filler: str
    references: ReferencesConfig
    A: float = 1.0
    relative: bool = False

    @staticmethod
    def from_params(params: "Params") -> "Prior | None":
        """The prior of ``params`` (None for ``model.prior: none``, the paper's formulation)."""
        m = params.model
        return None if m.prior == "none" else Prior(m.prior, params.references, float(params.data.A), m.relative)

    @staticmethod
    def from_checkpoint(ckpt: dict[str, Any]) -> "Prior | None":
        """The prior a ``model.pt`` was trained with (its ``prior``, ``references``, ``A``,
        ``relative`` entries; None for ``none`` or a model from before priors existed)."""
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
        return Prior(name, refs, float(ckpt.get("A", 1.0)), bool(ckpt.get("relative", False)))

    def inputs(self, inv_c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(N, H, W)`` camera inverse depth -> prior channels ``(N, 2, H, W)``, ``offset`` and
        ``scale`` (both ``(N, H, W)``): Δ* = offset + scale * network output, where offset =
        ``inv_c - filled`` (the filler's Δ) and scale = ``filled`` (relative; 1 where nothing
        could be filled) or 1 (absolute)."""
        inv_c = np.asarray(inv_c, dtype=np.float32)
        filled = fill(self.filler, inv_c, self.references, self.A)
        hole = (inv_c <= 0).astype(np.float32)
        scale = (np.where(filled > 0, filled, 1).astype(np.float32) if self.relative
                 else np.ones_like(filled))
        return np.stack([filled, hole], axis=1), (inv_c - filled).astype(np.float32), scale


def input_channels(feature_channels: Sequence[str], prior: Prior | None) -> list[str]:
    """The network's input channels: the features' channels, then the prior's (if any)."""
    return list(feature_channels) + (list(PRIOR_CHANNELS) if prior is not None else [])
