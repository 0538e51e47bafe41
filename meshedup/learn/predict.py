"""Inference with a trained model: ``model.pt`` -> Δ* for full feature-store frames.

``model.pt`` (written by :mod:`meshedup.learn.train`) is a plain dict loadable with
``torch.load(path, weights_only=True)``:

- ``format``: ``"meshedup-fcrn/1"``;
- ``state_dict``: FCRN weights; ``spec``: :class:`meshedup.learn.model.FCRNSpec` as a dict;
  ``members``: networks averaged (``train.members``; more than 1: ``state_dict`` is a
  :class:`meshedup.learn.model.Ensemble`'s, keys ``members.<i>.``, each member of ``spec``);
- ``features``: feature groups (``data.features`` it was trained with); ``channels``: the
  network's input channel names, in order (the features' channels, then with a prior
  :data:`meshedup.learn.prior.PRIOR_CHANNELS`); ``norm``: :class:`meshedup.learn.data.NormStats` as a dict;
- ``prior``: ``model.prior`` (a filler name or ``none``) and ``references``: the fillers'
  settings; with a prior the network's output is the residual over the filler (Δ* = offset +
  scale * output; ``relative``: ``model.relative``, scale = the filled inverse depth, else 1);
- ``scale``: the feature scale it was trained on; ``A``: inverse-depth scale of its data;
- ``train_sequences``, ``history`` (per-epoch metrics), ``params`` (model/train/data sections);
- ``calibrations``: the training stores' distinct rectified intrinsics ``K`` at ``scale``
  (nested lists); the learnt offset is applied only to frames of one of them
  (:func:`meshedup.learn.domain.for_calibration`; absent in older models: everywhere);
- ``per_scale``: ``{"s<scale>": the model.pt contents of a network trained at that scale}``
  (``train.per_scale``; empty without), applied to frames of its scale (:meth:`Predictor.at`);
- ``gate``: with a confidence channel (``spec.confidence``), ``{"k": k, "rows": [...]}``: the
  correction is applied where ``|r| > k * b`` (:func:`gate`), ``k`` chosen on the validation
  frames of the training sequences (``rows``; meshedup.learn.validation.choose_gate); ``k`` None
  with ``fallback`` (why, one line): the network did not beat its prior and ships as the prior.

A network runs only at the scale it was trained at. Frames of another scale (without a network
trained there, ``per_scale``) are corrected from the same frames at the training scale: the
network's output and log-confidence there are resized bilinearly to the frames' grid
(:func:`resize_frames`), gated with the training scale's k, and composed with the prior
computed on the frames themselves (:meth:`Predictor.predict_all` with ``coarse``).

Example::

    p = Predictor.load(Path("data/models/06/model.pt"))
    g = meshedup.core.store.open_group(features_zarr, "s0.5")
    delta = p.predict(g["features"][:4], g["features"].attrs["channels"], disabled=["area"])
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np
import torch

from meshedup.learn.data import DataError, NormStats, expand_features
from meshedup.core import store
from meshedup.core.errors import InputError
from meshedup.learn.prior import PRIOR_CHANNELS, Prior, input_channels
from meshedup.learn.model import FCRN, Ensemble, FCRNSpec, STRIDE, fold_batchnorm
from meshedup.core.channels import FEATURES

if TYPE_CHECKING:
    from meshedup.core.config import Params

MODEL_FORMAT = "meshedup-fcrn/1"


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Read ``model.pt``; DataError naming the file if it is missing or not a model."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: model file not found")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise DataError(f"{path}: cannot read model ({type(exc).__name__}: {exc})") from exc
    if not isinstance(ckpt, dict) or ckpt.get("format") != MODEL_FORMAT:
        raise DataError(f"{path}: not a {MODEL_FORMAT} model file")
    return ckpt


def gate(out: Any, scale: Any, k: float | None, base: Any = None) -> Any:
    """The gated network output: ``out`` where ``|out - base| > k * scale``, else ``base``, the
    abstaining method as a network output (:meth:`meshedup.learn.prior.Prior.abstain_output`;
    None: 0, the prior's correction); ``k`` None (or infinite) gives ``base`` everywhere, ``k``
    0 the output as it is wherever ``scale`` is finite. A scale that overflowed (``exp`` of the
    log-scale channel past float32's range: the network's confidence head saturated) is never
    applied, whatever ``k``. ``out``, ``scale`` (the Laplace scale b of its residual, same units)
    and ``base`` are numpy arrays."""
    base = np.zeros_like(out) if base is None else np.asarray(base, dtype=out.dtype)
    if k is None or not np.isfinite(k):
        return base.copy()
    finite = np.isfinite(scale)
    keep = finite & (np.abs(out - base) > k * np.where(finite, scale, 0))
    return np.where(keep, out, base)


def serving_model(model: FCRN | Ensemble, device: torch.device, channels_last: bool = False) -> FCRN | Ensemble:
    """The network as :class:`Predictor` runs it: BatchNorm folded (:func:`fold_batchnorm`), in
    eval mode on ``device``, in channels-last memory if ``channels_last`` (a copy; ``model``
    is unchanged)."""
    served = fold_batchnorm(model).to(device).eval()
    return served.to(memory_format=torch.channels_last) if channels_last else served


@dataclass
class Predictor:
    """A trained FCRN with its normalisation, in eval mode.

    :meth:`load` folds every BatchNorm into its convolution (:func:`meshedup.learn.model.fold_batchnorm`:
    the same function up to float rounding, about half the CPU time) and, with
    ``channels_last``, serves the network in channels-last (NHWC) memory, which oneDNN runs
    faster for the cpu profile's narrow layers (the same function up to float rounding; see
    ``evaluate.channels_last``). The prior's channels of the last batch are kept, so the
    feature ablation's passes over the same frames compute the filler once.

    Attributes:
        features: feature groups, in order. channels: their channel names (network input).
        scale: feature scale the model was trained on. stats: normalisation.
        batch: frames per forward pass. channels_last: the model and its inputs are NHWC.
        nets: by scale group, the networks trained at other scales (``per_scale``), each a
            Predictor of its own, which :meth:`predict_all` and :meth:`gate_at` hand their frames to.
    """

    model: FCRN | Ensemble
    features: list[str]
    channels: list[str]
    scale: float
    stats: NormStats
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    batch: int = 4
    meta: dict[str, Any] = field(default_factory=dict)
    prior: Prior | None = None
    channels_last: bool = False
    nets: dict[str, "Predictor"] = field(default_factory=dict)
    _prior_memo: tuple[Any, Any] | None = field(default=None, repr=False, compare=False)

    @classmethod
    def load(cls, model_pt: Path, device: str | torch.device = "cpu", batch: int | None = None,
             channels_last: bool = False) -> "Predictor":
        """Load ``model_pt``; checks that features, channels and normalisation agree."""
        return cls.from_checkpoint(load_checkpoint(model_pt), str(model_pt), device, batch, channels_last)

    @classmethod
    def from_checkpoint(cls, ckpt: dict[str, Any], model_pt: str, device: str | torch.device = "cpu",
                        batch: int | None = None, channels_last: bool = False) -> "Predictor":
        """:meth:`load` on a ``model.pt``'s contents (``model_pt`` names it in errors), with the
        networks of its other scales (``per_scale``) in :attr:`nets`."""
        features = list(ckpt["features"])
        channels = list(ckpt["channels"])
        try:
            prior = Prior.from_checkpoint(ckpt)
        except InputError as exc:  # name the file
            raise DataError(f"{model_pt}: {exc}") from exc
        if input_channels(expand_features(features), prior) != channels:
            raise DataError(f"{model_pt}: channels {channels} do not match features {features}")
        stats = NormStats.from_dict(ckpt["norm"])
        stats.check(channels, f"{model_pt} normalisation")
        spec = FCRNSpec.from_dict(ckpt["spec"])
        if spec.in_channels != len(channels):
            raise DataError(f"{model_pt}: network has {spec.in_channels} inputs, {len(channels)} channels")
        n_members = int(ckpt.get("members", 1))
        try:
            model = FCRN(spec) if n_members == 1 else Ensemble([FCRN(spec) for _ in range(n_members)])
            model.load_state_dict(ckpt["state_dict"])
        except (InputError, RuntimeError) as exc:   # no members; missing or unexpected keys, wrong shapes
            raise DataError(f"{model_pt}: weights do not match its spec and {n_members} member(s): {exc}") from exc
        dev = torch.device(device)
        model = serving_model(model, dev, channels_last)
        meta = {k: ckpt.get(k) for k in ("train_sequences", "history", "params", "A", "surface_offset",
                                         "surface_offset_check", "fallback", "gate", "calibrations")}
        nets = {grp: cls.from_checkpoint(sub, f"{model_pt} [per_scale {grp}]", device, batch, channels_last)
                for grp, sub in (ckpt.get("per_scale") or {}).items()}
        return cls(model, features, channels, float(ckpt["scale"]), stats, dev,
                   int(batch or ckpt.get("infer_batch", 4)), meta, prior, bool(channels_last), nets)

    def at(self, scale: float | None) -> "Predictor":
        """The network for frames at feature scale ``scale``: the one trained at that scale
        (:attr:`nets`, ``train.per_scale``) where the model has one, else this one."""
        if scale is None or np.isclose(scale, self.scale):
            return self
        return self.nets.get(store.scale_group(scale), self)

    @property
    def scales(self) -> list[float]:
        """The scales a network of this model was trained at, the training scale first."""
        return [self.scale, *(q.scale for q in self.nets.values())]

    def input_tensor(self, features: np.ndarray, channels: Sequence[str],
                     disabled: Sequence[str] = ()) -> tuple[np.ndarray, tuple[int, int], Any]:
        """The network's input for ``(N, C_store, H, W)`` store frames: the model's channels
        selected (and with a prior, computed), normalised, channels of ``disabled`` groups set
        to 0 (= their training mean), replicate-padded at the bottom/right to the stride.

        Returns ``(x, (H, W), offset)``: ``x`` is ``(N, C, Hp, Wp)`` float32, laid out
        channels-last in memory if :attr:`channels_last` (one buffer, written once: no
        separate pad or layout copy); ``offset`` is the prior's ``(offset, scale)`` or None."""
        if features.ndim != 4 or features.shape[1] != len(channels):
            raise DataError(f"predict: features must be (N, {len(channels)}, H, W) matching "
                            f"`channels`, got shape {features.shape}")
        channels = list(channels)
        own = [c for c in self.channels if c not in PRIOR_CHANNELS]
        prior_needs = ["invdepth", *self.prior.guide_channels] if self.prior is not None else []
        missing = [c for c in own + prior_needs if c not in channels]
        if missing:
            raise DataError(f"predict: store channels lack {missing} that the model was "
                            f"trained on (model: {self.channels}; store: {channels})")
        bad = [g for g in disabled if g not in FEATURES]
        if bad:
            raise DataError(f"predict: unknown feature group(s) to disable {bad}; known {sorted(FEATURES)}")
        unused = [g for g in disabled if g not in self.features]
        if unused:
            raise DataError(f"predict: cannot disable {unused}: the model uses only {self.features}")
        n, (h, w), c = features.shape[0], features.shape[2:], len(self.channels)
        hp, wp = h + (-h) % STRIDE, w + (-w) % STRIDE
        if self.channels_last:
            x = np.empty((n, hp, wp, c), dtype=np.float32).transpose(0, 3, 1, 2)
        else:
            x = np.empty((n, c, hp, wp), dtype=np.float32)
        inner = x[:, :, :h, :w]
        for j, name in enumerate(own):
            inner[:, j] = features[:, channels.index(name)]
        offset = None
        if self.prior is not None:
            pri, off, scale = self._prior_inputs(*self._prior_frames(features, channels))
            offset = (off, scale)
            inner[:, len(own):] = pri
        # in place: the same float32 operations as NormStats.apply, without its temporaries
        inner -= self.stats.mean[:, None, None]
        inner /= self.stats.std[:, None, None]
        off = set(expand_features(list(disabled))) if disabled else set()
        for j, name in enumerate(self.channels):
            if name in off:
                inner[:, j] = 0.0
        if not np.isfinite(inner).all():
            raise DataError("predict: non-finite feature values")
        x[:, :, h:, :w] = inner[:, :, h - 1:h]       # replicate padding, as pad_to_stride
        x[:, :, :, w:] = x[:, :, :, w - 1:w]
        return x, (h, w), offset

    def _prior_frames(self, features: np.ndarray, channels: Sequence[str]
                      ) -> tuple[np.ndarray, np.ndarray | None]:
        """The camera inverse depth ``(N, H, W)`` and the prior's guide of store frames."""
        assert self.prior is not None
        chans = list(channels)
        guide = (features[:, [chans.index(c) for c in self.prior.guide_channels]]
                 if self.prior.guide_channels else None)
        return features[:, chans.index("invdepth")], guide

    def _prior_inputs(self, inv_c: np.ndarray, guide: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`Prior.inputs`, computed once for the same frames (keyed by their bytes)."""
        assert self.prior is not None
        inv_c = np.ascontiguousarray(inv_c, dtype=np.float32)
        h = hashlib.blake2b(inv_c.tobytes(), digest_size=16)
        if guide is not None:
            guide = np.ascontiguousarray(guide, dtype=np.float32)
            h.update(guide.tobytes())
        key = (inv_c.shape, h.digest())
        if self._prior_memo is None or self._prior_memo[0] != key:
            self._prior_memo = (key, self.prior.inputs(inv_c, guide))
        return self._prior_memo[1]

    @property
    def gate_k(self) -> float | None:
        """The shipped gate's k (None: the prior everywhere; 0: the network everywhere)."""
        if self.meta.get("fallback"):
            return None
        g = self.meta.get("gate") or {}
        return float(g["k"]) if g.get("k") is not None else 0.0

    def gate_at(self, scale: float | None) -> float | None:
        """The gate's k for frames at feature scale ``scale``: that of the network that
        corrects them (:meth:`at`; a network trained at ``scale``, else this one, whose output
        is resized from its training scale and gated as there)."""
        return self.at(scale).gate_k

    def runs_at(self, scale: float | None) -> float:
        """The scale whose frames the network that corrects frames at ``scale`` runs on (its
        training scale): where it differs from ``scale``, :meth:`predict_all` needs them as
        ``coarse``."""
        return self.at(scale).scale

    @property
    def has_confidence(self) -> bool:
        return bool(self.model.spec.confidence)

    def predict(self, features: np.ndarray, channels: Sequence[str],
                disabled: Sequence[str] = (), scale: float | None = None,
                coarse: np.ndarray | None = None) -> np.ndarray:
        """Δ* for full frames, as the model ships: gated (:meth:`predict_all`).

        Args:
            features: ``(N, C_store, H, W)`` float32, a feature store's ``features`` frames.
            channels: the store's channel names (its ``channels`` attribute), ``C_store`` long.
            disabled: feature groups to switch off (set to their training mean).
            scale: the frames' feature scale (None: the training scale's).
            coarse: the same frames at :meth:`runs_at` ``(scale)``, same channels, when that
                differs from ``scale``.
        Returns:
            ``(N, H, W)`` float32, predicted inverse-depth error Δ* (A/m, the model's A) on
            every pixel (mask it yourself); corrected inverse depth = ``invdepth - Δ*``.
        """
        return self.predict_all(features, channels, disabled, scale, coarse).delta

    def _network(self, features: np.ndarray, channels: Sequence[str], disabled: Sequence[str],
                 log_scale: bool = False) -> tuple[np.ndarray, np.ndarray | None, Any]:
        """On frames of the network's own scale: its output and its Laplace scale b (``log_scale``:
        log b; None without a confidence channel), ``(N, H, W)`` each, and the prior's ``(offset, scale)``."""
        x, (h, w), offset = self.input_tensor(features, channels, disabled)
        n = x.shape[0]
        out = np.empty((n, h, w), dtype=np.float32)
        b = np.empty((n, h, w), dtype=np.float32) if self.has_confidence else None
        with torch.inference_mode():
            for s in range(0, n, self.batch):
                y = self.model(torch.from_numpy(x[s:s + self.batch]).to(self.device))[:, :, :h, :w]
                out[s:s + self.batch] = y[:, 0].float().cpu().numpy()
                if b is not None:
                    b[s:s + self.batch] = (y[:, 1] if log_scale else torch.exp(y[:, 1])).float().cpu().numpy()
        return out, b, offset

    def predict_all(self, features: np.ndarray, channels: Sequence[str],
                    disabled: Sequence[str] = (), scale: float | None = None,
                    coarse: np.ndarray | None = None) -> "Prediction":
        """Every output for full frames (:class:`Prediction`, each ``(N, H, W)``, A/m): Δ* as it
        ships (gated), the network's Δ* everywhere, its confidence and where it is applied.

        Gated: the abstaining method's Δ (``model.abstain``, by default the prior's) where the
        network abstains (:func:`gate` with :meth:`gate_at`), the network's elsewhere; with a
        fallback model, the abstaining method's everywhere. ``scale``: the
        frames' feature scale. A network trained at that scale (:meth:`at`) runs on them; else
        this network runs on ``coarse`` (the same frames at its training scale, required then)
        and its output and log-confidence are resized to the frames' grid; the prior is the
        frames' own."""
        net = self.at(scale)
        if net is not self:
            return net.predict_all(features, channels, disabled, None)
        if scale is None or np.isclose(scale, self.scale):
            out, b, offset = self._network(features, channels, disabled)
        else:
            if coarse is None or coarse.shape[0] != features.shape[0]:
                raise DataError(f"predict: frames at scale {scale:g} are corrected by the network of "
                                f"scale {self.scale:g} run on the same frames at that scale: pass them "
                                f"as coarse ({features.shape[0]} frames)")
            out, log_b, _ = self._network(coarse, channels, disabled, log_scale=True)
            size = features.shape[2:]
            out = resize_frames(out, size)
            b = None if log_b is None else resize_log_scale(log_b, size)
            offset = None
            if self.prior is not None:  # the prior's fill and offset of the frames themselves
                _, off, sc = self._prior_inputs(*self._prior_frames(features, channels))
                offset = (off, sc)
        # what ships where the network abstains, as a network output: 0 (the prior) or model.abstain's
        base = None
        if offset is not None and self.prior is not None and self.prior.abstain is not None:
            base = self.prior.abstain_output(*self._prior_frames(features, channels), *offset)
        if base is None:
            base = np.zeros_like(out)
        k = self.gate_k
        if k == 0.0:  # everywhere, as validation scored it (:func:`gate`): not where b overflowed
            applied = np.ones(out.shape, bool) if b is None else np.isfinite(b)
            gated = out if applied.all() else np.where(applied, out, base)
        else:
            gated = gate(out, b, k, base) if b is not None else base.copy()
            applied = gated != base
        if offset is None:
            return Prediction(gated, out, b, applied)
        off, sc = offset
        return Prediction((off + sc * gated).astype(np.float32), (off + sc * out).astype(np.float32),
                          None if b is None else (np.abs(sc) * b).astype(np.float32), applied)


def resize_frames(a: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``(N, h, w)`` float32 frames resized bilinearly to ``size`` = ``(H, W)`` (OpenCV,
    pixel centres aligned: a 2x upsampling spreads each coarse pixel over its 2x2 fine pixels)."""
    import cv2

    h, w = int(size[0]), int(size[1])
    return np.stack([cv2.resize(np.ascontiguousarray(f, dtype=np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
                     for f in a]).astype(np.float32, copy=False)


def resize_log_scale(log_b: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The Laplace scale b on a grid of ``size`` from ``(N, h, w)`` log b: log b resized
    (:func:`resize_frames`), then exponentiated. An overflowed log b (+inf: an ensemble's mixture
    variance past float32, a saturated head) enters the interpolation as float32's largest
    value, so every fine pixel it contributes to gets b = inf (never applied, :func:`gate`) and
    the others keep their finite b; as +inf itself it would give 0 · inf = NaN where its weight
    is 0."""
    top = np.float32(np.finfo(np.float32).max)
    with np.errstate(over="ignore"):
        return np.exp(resize_frames(np.minimum(log_b, top), size))


@dataclass
class Prediction:
    """:meth:`Predictor.predict_all`'s outputs, each ``(N, H, W)``.

    Attributes:
        delta: Δ* as the model ships it (gated; the prior's, or ``model.abstain``'s, where it
            abstains), float32 A/m.
        raw: the network's Δ* on every pixel (ungated), float32 A/m.
        scale: the Laplace scale b of ``raw``'s error (its expected absolute error, A/m), or None
            for a network without a confidence channel.
        applied: bool, where ``delta`` is the network's (elsewhere: the abstaining method's).
    """

    delta: np.ndarray
    raw: np.ndarray
    scale: np.ndarray | None
    applied: np.ndarray


def load_fold_predictor(model_pt: Path, fold: str, params: "Params") -> Predictor:
    """Load a fold's ``model.pt`` on ``train.device`` for scoring held-out sequence ``fold``;
    refuses a model trained on that sequence or with another ``data.A`` (DataError naming
    the file)."""
    from meshedup.core.device import select_device

    model_pt = Path(model_pt)
    device = select_device(params.train.device, params.train.threads)
    p = Predictor.load(model_pt, device=device, batch=params.evaluate.batch_frames,
                       channels_last=params.evaluate.channels_last)
    # train_sequences holds sequence names or their feature-store paths (<seq>.zarr)
    trained_on = [Path(str(s)).name.removesuffix(".zarr")
                  for q in (p, *p.nets.values()) for s in (q.meta.get("train_sequences") or [])]
    if fold in trained_on:
        raise DataError(f"{model_pt}: trained on {trained_on}, which includes the held-out "
                        f"sequence {fold}: its scores would not be honest")
    model_A = p.meta.get("A")
    if model_A is not None and abs(float(model_A) - params.data.A) > 1e-9 * params.data.A:
        raise DataError(f"{model_pt}: trained with A={model_A}, params data.A={params.data.A}")
    return p
