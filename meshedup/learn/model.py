"""FCRN for inverse-depth error prediction (the paper's Table III; Laina et al. 2016).

Layout, input ``(N, F, H, W)`` -> output ``(N, 1, H, W)`` (H, W multiples of :data:`STRIDE`):

- encoder: a hand-written ResNet-50 (torchvision's layer names ``conv1``, ``bn1``, ``maxpool``,
  ``layer1``..``layer4``, and ``downsample`` in the first block of each stage): 7x7/2
  convolution to 64 channels, 3x3/2 max pool, bottleneck stages to 256, 512, 1024, 2048
  channels at strides 4, 8, 16, 32 (a 64x96 crop reaches 2x3x2048, as in Table III);
- decoder: five up-projection blocks (``up1``..``up5``) to 1024, 512, 256, 128, 32 channels,
  each doubling the resolution, and a final 3x3 convolution (``final``, with bias) to one
  channel, no activation (the error Δ is signed);
- optional full-resolution refinement (``refine: R > 0``, not in the paper): the last
  up-projection's output concatenated with the network's own input, 3x3 conv to R channels ->
  BN -> ReLU (``refine``), then ``final``. FCRN has no skip connections, so its output is
  smooth at the 1/32 bottleneck's scale; where the camera mesh has a hole beside a good
  surface, the hole's large Δ bleeds a few pixels into the good surface. The refinement sees
  each pixel's own features (hole or not) and can keep that edge sharp. ``refine: 0`` is the
  paper's network;
- optional skip connections (``skips: true``, not in the paper): the encoder outputs at strides
  16, 8, 4, 2 (``layer3``, ``layer2``, ``layer1``, the stem) go through a 1x1 convolution
  (``skip1..skip4``, zero-initialised, so training starts from the plain FCRN) and are added
  to the outputs of ``up1..up4``, U-Net style, so the decoder sees sharp edges.

Up-projection (Laina et al., Fig. 2(c)): 2x un-pooling (each value to the top-left of a 2x2
block of zeros), then two branches: 5x5 conv -> BN -> CReLU -> 3x3 conv -> BN, and 5x5 conv ->
BN; their sum -> ReLU. It is computed in the *fast* form: the 5x5 kernel applied to the
un-pooled map equals four small kernels on the low-resolution map whose outputs interleave;
here the four are gathered from the 5x5 weights into one 3x3 convolution with 4x the output
channels and interleaved by ``pixel_shuffle`` — exactly the un-pooled result (see
:func:`unpool_conv5x5_reference`, tested), with the parameters of the 5x5 form.

CReLU (Shang et al. 2016), ``concat(relu(x), relu(-x))``, is used on the intermediate layer of
every up-projection block (between the 5x5 and the 3x3 convolution of the upper branch). As in
Shang et al., the convolution before it has half the filters (``out // 2``), so the CReLU
output has the block's width and every channel count of Table III holds. Block outputs (the
sum) use a plain ReLU, the encoder is ResNet-50 unchanged. ``crelu: false`` gives Laina's
block (the first conv with ``out`` filters and a ReLU).

Width multiplier ``width`` scales every channel count (rounded, at least 2 and even in the
decoder so CReLU halves exactly); ``blocks`` sets the bottleneck blocks per stage (ResNet-50:
3, 4, 6, 3). ``width=1, blocks=[3, 4, 6, 3]`` is the paper's network.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from meshedup.core.errors import InputError

if TYPE_CHECKING:
    from meshedup.core.config import ModelConfig

STRIDE = 32
"""Total downsampling of the encoder: inputs must be multiples of this (pad, then crop)."""

ENCODER_CHANNELS = (256, 512, 1024, 2048)
"""Output channels of ResNet-50 stages layer1..layer4 (width 1)."""
DECODER_CHANNELS = (1024, 512, 256, 128, 32)
"""Output channels of the five up-projection blocks (width 1, Table III)."""
INPUT_CONVS = ("conv1.weight", "refine.0.weight")
"""Weights that read the network input: in ``refine.0`` the input's channels follow the
decoder's (``cat([decoder, input])``); fine-tuning on other features maps them by name."""
SKIP_SOURCES = ("layer3", "layer2", "layer1", "conv1")
"""With ``skips``: encoder outputs added (1x1 projection ``skip1..skip4``) to ``up1..up4``'s outputs."""
STEM_CHANNELS = 64
EXPANSION = 4


@dataclass(frozen=True)
class FCRNSpec:
    """Everything needed to rebuild a network (saved in ``model.pt``)."""

    in_channels: int
    width: float = 1.0
    blocks: tuple[int, ...] = (3, 4, 6, 3)
    crelu: bool = True
    refine: int = 0
    skips: bool = False
    confidence: bool = False

    def to_dict(self) -> dict:
        return {"in_channels": self.in_channels, "width": self.width,
                "blocks": list(self.blocks), "crelu": self.crelu, "refine": self.refine,
                "skips": self.skips, "confidence": self.confidence}

    @staticmethod
    def from_dict(d: dict) -> "FCRNSpec":
        return FCRNSpec(int(d["in_channels"]), float(d["width"]), tuple(int(b) for b in d["blocks"]),
                        bool(d["crelu"]), int(d["refine"]), bool(d.get("skips", False)),
                        bool(d.get("confidence", False)))


def scaled(channels: int, width: float, even: bool = False) -> int:
    """``channels * width`` rounded, at least 2 (and even when ``even``)."""
    c = max(2, int(round(channels * width)))
    if even and c % 2:
        c += 1
    return c


class CReLU(nn.Module):
    """Concatenated ReLU: ``(N, C, H, W) -> (N, 2C, H, W)``, ``[relu(x), relu(-x)]``."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([F.relu(x), F.relu(-x)], dim=1)


class Bottleneck(nn.Module):
    """ResNet-50 bottleneck (torchvision v1.5: the stride sits on the 3x3 convolution)."""

    def __init__(self, inplanes: int, planes: int, stride: int = 1,
                 downsample: nn.Module | None = None) -> None:
        super().__init__()
        out = planes * EXPANSION
        self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride=stride, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, out, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(out)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.relu(self.bn2(self.conv2(y)))
        y = self.bn3(self.conv3(y))
        return self.relu(y + identity)


def _phase_taps(w: torch.Tensor, dim: int) -> torch.Tensor:
    """Split a size-5 kernel axis ``dim`` into (2 phases, 3 taps at low-resolution offsets -1, 0,
    +1): the even output phase reads kernel rows 0, 2, 4, the odd one a zero tap and rows 1, 3.
    Strided slices and a zero pad, not an index gather: every weight lands in exactly one place,
    so the values and their gradients are the same, and the backward pass is a copy rather than
    an accumulating scatter."""
    even = w[(slice(None),) * dim + (slice(0, 5, 2),)]
    odd = w[(slice(None),) * dim + (slice(1, 5, 2),)]
    pad = [0, 0] * (w.dim() - 1 - dim) + [1, 0]
    return torch.stack([even, F.pad(odd, pad)], dim)


def unpool_phase_weights(weight: torch.Tensor,
                         bias: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
    """The 3x3 convolution of :func:`fast_unpool_conv5x5`: ``(O, C, 5, 5)`` weights (and
    ``(O,)`` bias) -> ``(4 O, C, 3, 3)`` phase weights (and ``(4 O,)`` bias), output channel
    ``o * 4 + r * 2 + s`` for the output pixel phase (r, s)."""
    o, c = weight.shape[:2]
    # (O, C, 5, 5) -> (O, C, 2[r], 3[dy], 5) -> (O, C, 2[r], 3[dy], 2[s], 3[dx])
    w = _phase_taps(_phase_taps(weight, 2), 4)
    w = w.permute(0, 2, 4, 1, 3, 5).reshape(o * 4, c, 3, 3)  # channel = o*4 + r*2 + s
    return w, (None if bias is None else bias.repeat_interleave(4))


def fast_unpool_conv5x5(x: torch.Tensor, weight: torch.Tensor,
                        bias: torch.Tensor | None = None) -> torch.Tensor:
    """``conv5x5(unpool2x(x))`` (padding 2) computed as one 3x3 conv + pixel shuffle.

    Args:
        x: ``(N, C, H, W)``.
        weight: ``(O, C, 5, 5)``.
        bias: ``(O,)`` or None.
    Returns:
        ``(N, O, 2H, 2W)``.
    """
    w, b = unpool_phase_weights(weight, bias)
    return F.pixel_shuffle(F.conv2d(x, w, b, padding=1), 2)


def unpool_conv5x5_reference(x: torch.Tensor, weight: torch.Tensor,
                             bias: torch.Tensor | None = None) -> torch.Tensor:
    """The slow literal form: zero-insertion un-pooling (value at the top-left) + 5x5 conv."""
    n, c, h, w = x.shape
    up = x.new_zeros(n, c, 2 * h, 2 * w)
    up[:, :, ::2, ::2] = x
    return F.conv2d(up, weight, bias, padding=2)


class UpProjection(nn.Module):
    """Laina et al.'s up-projection, ``(N, in, H, W) -> (N, out, 2H, 2W)`` (see module doc).

    Parameters: ``conv1`` (5x5, upper branch, ``mid`` filters), ``bn1``, ``conv2`` (3x3),
    ``bn2``, ``proj`` (5x5, lower branch), ``bn_proj``. Both 5x5 convolutions read the same
    un-pooled map, so they run as one fast convolution.
    """

    def __init__(self, inplanes: int, planes: int, crelu: bool = True) -> None:
        super().__init__()
        mid = planes // 2 if crelu else planes
        self.mid = mid
        self.conv1 = nn.Conv2d(inplanes, mid, 5, padding=2, bias=False)
        self.bn1 = nn.BatchNorm2d(mid)
        self.act = CReLU() if crelu else nn.ReLU()
        self.conv2 = nn.Conv2d(2 * mid if crelu else mid, planes, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.proj = nn.Conv2d(inplanes, planes, 5, padding=2, bias=False)
        self.bn_proj = nn.BatchNorm2d(planes)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        both = fast_unpool_conv5x5(x, torch.cat([self.conv1.weight, self.proj.weight]))
        upper, lower = both[:, :self.mid], both[:, self.mid:]
        upper = self.bn2(self.conv2(self.act(self.bn1(upper))))
        return F.relu(upper + self.bn_proj(lower))


CONFIDENCE_INIT_LOG_SCALE = -3.0
"""Initial log Laplace scale of the confidence head (b = 0.05 in the network's output units)."""


class FCRN(nn.Module):
    """Fully convolutional residual network, ``(N, F, H, W) -> (N, 1, H, W)``.

    With ``spec.confidence`` the output has a second channel, ``log b``: the log scale of a
    Laplace distribution of the first channel's residual (a per-pixel confidence, trained by
    :func:`meshedup.learn.losses.laplace_nll` on the residual and the decoder features, both
    detached, so that the first channel is the same function, trained the same way, as without it).

    ``H`` and ``W`` must be multiples of :data:`STRIDE` (use :func:`pad_to_stride`).
    """

    def __init__(self, spec: FCRNSpec) -> None:
        super().__init__()
        if len(spec.blocks) != 4 or min(spec.blocks) < 1:
            raise InputError(f"model.blocks must be 4 positive counts, got {list(spec.blocks)}")
        if spec.in_channels < 1 or spec.width <= 0 or spec.refine < 0:
            raise InputError(f"bad FCRN spec {spec} (model.width, model.refine, features)")
        self.spec = spec
        w = spec.width
        stem = scaled(STEM_CHANNELS, w)
        self.conv1 = nn.Conv2d(spec.in_channels, stem, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(stem)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        inplanes = stem
        enc_out = [stem]  # channels at strides 2, 4, 8, 16 (stem, layer1..layer3)
        for i, (n_blocks, out) in enumerate(zip(spec.blocks, ENCODER_CHANNELS)):
            planes = scaled(out // EXPANSION, w)
            stride = 1 if i == 0 else 2
            layers: list[nn.Module] = []
            for b in range(n_blocks):
                ds = None
                if b == 0 and (stride != 1 or inplanes != planes * EXPANSION):
                    ds = nn.Sequential(
                        nn.Conv2d(inplanes, planes * EXPANSION, 1, stride=stride, bias=False),
                        nn.BatchNorm2d(planes * EXPANSION))
                layers.append(Bottleneck(inplanes, planes, stride if b == 0 else 1, ds))
                inplanes = planes * EXPANSION
            setattr(self, f"layer{i + 1}", nn.Sequential(*layers))
            enc_out.append(inplanes)
        for i, out in enumerate(DECODER_CHANNELS):
            planes = scaled(out, w, even=True)
            setattr(self, f"up{i + 1}", UpProjection(inplanes, planes, spec.crelu))
            if spec.skips and i < len(SKIP_SOURCES):
                # up{i+1} works at stride 16 / 2**i: the encoder output of the same stride
                setattr(self, f"skip{i + 1}", nn.Conv2d(enc_out[3 - i], planes, 1, bias=True))
            inplanes = planes
        if spec.refine:
            self.refine = nn.Sequential(
                nn.Conv2d(inplanes + spec.in_channels, spec.refine, 3, padding=1, bias=False),
                nn.BatchNorm2d(spec.refine), nn.ReLU(inplace=True))
            inplanes = spec.refine
        self.final = nn.Conv2d(inplanes, 1, 3, padding=1, bias=True)
        self._init_weights()
        if spec.confidence:
            # initialised without drawing random numbers, so that the rest of the network starts
            # (and, its input detached, trains) exactly as without it
            self.confidence = nn.Conv2d(inplanes, 1, 3, padding=1, bias=True)
            nn.init.zeros_(self.confidence.weight)
            nn.init.constant_(self.confidence.bias, CONFIDENCE_INIT_LOG_SCALE)

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        nn.init.normal_(self.final.weight, std=1e-3)  # start near Δ = 0 (the uncorrected mesh)
        nn.init.zeros_(self.final.bias)
        for i in range(len(SKIP_SOURCES)):
            if hasattr(self, f"skip{i + 1}"):  # start as the plain FCRN: skips add 0
                nn.init.zeros_(getattr(self, f"skip{i + 1}").weight)
                nn.init.zeros_(getattr(self, f"skip{i + 1}").bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != self.spec.in_channels:
            raise ValueError(f"FCRN expects (N, {self.spec.in_channels}, H, W), got {tuple(x.shape)}")
        if x.shape[2] % STRIDE or x.shape[3] % STRIDE:
            raise ValueError(f"FCRN input H, W must be multiples of {STRIDE}, got {tuple(x.shape[2:])}"
                             " (pad with meshedup.learn.model.pad_to_stride)")
        s2 = self.relu(self.bn1(self.conv1(x)))
        s4 = self.layer1(self.maxpool(s2))
        s8 = self.layer2(s4)
        s16 = self.layer3(s8)
        y = self.layer4(s16)
        if self.spec.skips:
            for i, e in enumerate((s16, s8, s4, s2)):
                y = getattr(self, f"up{i + 1}")(y) + getattr(self, f"skip{i + 1}")(e)
            y = self.up5(y)
        else:
            y = self.up5(self.up4(self.up3(self.up2(self.up1(y)))))
        if self.spec.refine:
            y = self.refine(torch.cat([y, x], dim=1))
        if self.spec.confidence:
            return torch.cat([self.final(y), self.confidence(y.detach())], dim=1)
        return self.final(y)


def pad_to_stride(x: torch.Tensor, stride: int = STRIDE) -> tuple[torch.Tensor, tuple[int, int]]:
    """Replicate-pad ``(N, C, H, W)`` at the bottom/right to multiples of ``stride``.

    Returns the padded tensor and the original ``(H, W)`` to crop the output back to.
    """
    h, w = x.shape[-2:]
    ph, pw = (-h) % stride, (-w) % stride
    if ph or pw:
        x = F.pad(x, (0, pw, 0, ph), mode="replicate")
    return x, (h, w)


def build_model(in_channels: int, width: float, blocks: Sequence[int], crelu: bool, refine: int = 0,
                skips: bool = False, confidence: bool = False) -> FCRN:
    """An FCRN from params (``model`` section) and the number of input channels."""
    return FCRN(FCRNSpec(int(in_channels), float(width), tuple(int(b) for b in blocks), bool(crelu),
                         int(refine), bool(skips), bool(confidence)))


def model_from_config(cfg: "ModelConfig", in_channels: int) -> FCRN:
    """The FCRN of a params ``model`` section (meshedup.core.config.ModelConfig) for ``in_channels``."""
    return build_model(in_channels, cfg.width, cfg.blocks, cfg.crelu, cfg.refine, cfg.skips, cfg.confidence)


class Ensemble(nn.Module):
    """Networks of one spec averaged into one (a deep ensemble, ``train.members``; Lakshminarayanan
    et al. 2017), with an FCRN's interface (``spec``, the same output channels).

    Output channel 0 is the members' mean correction. With ``spec.confidence`` channel 1 is the
    log scale of the mixture of the members' Laplace distributions (mean μ_i, scale b_i; a
    Laplace of scale b has variance 2 b²): b = sqrt(mean(2 b_i² + μ_i²) − mean(μ_i)²) / √2, so a
    pixel where members disagree is less confident than any of them says it is."""

    def __init__(self, members: Sequence[nn.Module]) -> None:
        super().__init__()
        if len(members) < 2:
            raise InputError(f"an ensemble needs two or more members, got {len(members)}")
        specs = {m.spec for m in members}
        if len(specs) != 1:
            raise InputError(f"ensemble members differ in their spec: {sorted(map(str, specs))}")
        self.members = nn.ModuleList(members)

    @property
    def spec(self) -> FCRNSpec:
        return self.members[0].spec

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        ys = torch.stack([m(x) for m in self.members])   # (K, N, C, H, W)
        mu = ys[:, :, 0]
        mean = mu.mean(0)
        if not self.spec.confidence:
            return mean[:, None]
        b = torch.exp(ys[:, :, 1])
        var = ((2 * b ** 2 + mu ** 2).mean(0) - mean ** 2).clamp(min=torch.finfo(mu.dtype).tiny)
        return torch.stack([mean, 0.5 * torch.log(var / 2)], 1)


def member_states(state_dict: dict[str, torch.Tensor], members: int) -> list[dict[str, torch.Tensor]]:
    """The members' own state dicts in a ``model.pt``'s ``state_dict`` (``members`` of them, keys
    ``members.<i>.``; one network's as it is)."""
    if members == 1:
        return [state_dict]
    return [{k[len(f"members.{i}."):]: v for k, v in state_dict.items() if k.startswith(f"members.{i}.")}
            for i in range(members)]


def count_parameters(model: nn.Module) -> int:
    """Trainable parameters (BN running statistics are buffers, not counted)."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def fold_batchnorm(model: nn.Module) -> nn.Module:
    """Inference copy with every BatchNorm folded into the preceding conv (eval mode only).

    Works on this module's structure (conv->bn pairs by name); the result gives the same
    output as ``model.eval()`` up to float rounding. The up-projections' two 5x5 convolutions
    are also turned into their 3x3 phase weights once (:func:`unpool_phase_weights`), which
    training recomputes at every step (a fifth of an inference pass on a CPU).
    """
    import copy

    if isinstance(model, Ensemble):
        return Ensemble([fold_batchnorm(x) for x in model.members]).eval()
    m = copy.deepcopy(model).eval()

    def fold(conv: nn.Conv2d, bn: nn.BatchNorm2d) -> None:
        scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
        conv.weight.data = conv.weight.data * scale.reshape(-1, 1, 1, 1)
        b = conv.bias.data if conv.bias is not None else torch.zeros_like(bn.running_mean)
        conv.bias = nn.Parameter((b - bn.running_mean) * scale + bn.bias)

    with torch.no_grad():
        if isinstance(m, FCRN):
            fold(m.conv1, m.bn1)
            m.bn1 = nn.Identity()
            if m.spec.refine:
                fold(m.refine[0], m.refine[1])
                m.refine[1] = nn.Identity()
        for mod in m.modules():
            if isinstance(mod, Bottleneck):
                for c, b in (("conv1", "bn1"), ("conv2", "bn2"), ("conv3", "bn3")):
                    fold(getattr(mod, c), getattr(mod, b))
                    setattr(mod, b, nn.Identity())
                if mod.downsample is not None:
                    fold(mod.downsample[0], mod.downsample[1])
                    mod.downsample[1] = nn.Identity()
            elif isinstance(mod, UpProjection):
                mod.__class__ = _FoldedUpProjection
                fold(mod.conv1, mod.bn1)
                fold(mod.proj, mod.bn_proj)
                fold(mod.conv2, mod.bn2)
                mod.bn1, mod.bn2, mod.bn_proj = nn.Identity(), nn.Identity(), nn.Identity()
                w, b = unpool_phase_weights(torch.cat([mod.conv1.weight, mod.proj.weight]),
                                            torch.cat([mod.conv1.bias, mod.proj.bias]))
                mod.register_buffer("phase_weight", w.contiguous())
                mod.register_buffer("phase_bias", b)
                del mod.conv1, mod.proj
    return m


class _FoldedUpProjection(UpProjection):
    """UpProjection whose BNs were folded into conv biases (see :func:`fold_batchnorm`)."""

    phase_weight: torch.Tensor
    phase_bias: torch.Tensor

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        both = F.pixel_shuffle(F.conv2d(x, self.phase_weight, self.phase_bias, padding=1), 2)
        upper, lower = both[:, :self.mid], both[:, self.mid:]
        return F.relu(self.conv2(self.act(upper)) + lower)
