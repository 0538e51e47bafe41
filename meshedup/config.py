"""Typed configuration: one dataclass per section of ``params.yaml``.

``params.yaml`` is the only place a stage reads numbers from. It is composed with Hydra's
compose API (so command-line overrides use Hydra's grammar, e.g. ``train.lr=3e-4``), the
selected profile (``profile: cpu`` or ``paper``, from the ``profiles`` section) is merged on
top, and the result is validated against these dataclasses by OmegaConf: an unknown key or a
value of the wrong type raises :class:`ConfigError` naming the key.

Each field carries a docstring with its unit and convention (nerfstudio style). Sections are
owned by the modules named in their docstring; add fields here, never numbers in code.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence

from omegaconf import MISSING, OmegaConf
from omegaconf.errors import OmegaConfBaseException


class ConfigError(ValueError):
    """A params file or override that does not match the schema."""


@dataclass
class DataConfig:
    """Where the sequences come from and which feature channels the network sees."""

    source: str = "synthetic"
    """``synthetic`` (generate KITTI-layout sequences) or ``kitti`` (read ``kitti_root``)."""
    kitti_root: Optional[str] = None
    """Root of a KITTI odometry tree (the folder holding ``sequences/`` and ``poses/``)."""
    sequences: list[str] = field(default_factory=lambda: ["00", "05", "06"])
    """Sequence names, two digits as in KITTI."""
    A: float = 1.0
    """Inverse-depth scale: inverse depth is A/d with d in metres (A = 1 gives 1/m)."""
    features: list[str] = field(
        default_factory=lambda: ["rgb", "invdepth", "area", "normal", "edge_ratio", "view_angle"]
    )
    """Feature groups fed to the network, by name (see meshedup.render.features.FEATURES)."""


@dataclass
class SynthConfig:
    """Synthetic street generator (meshedup.synth). Distances in metres, angles in degrees."""

    frames: int = 60
    """Frames per sequence."""
    seeds: dict[str, int] = field(default_factory=lambda: {"00": 0, "05": 5, "06": 6})
    """Random seed per sequence name; a sequence without an entry is an error."""
    image_width: int = 1241
    """Image width in pixels (KITTI 00: 1241)."""
    image_height: int = 376
    """Image height in pixels (KITTI 00: 376)."""
    focal: float = 718.856
    """Focal length fx = fy in pixels (KITTI 00)."""
    cx: float = 607.1928
    """Principal point x in pixels."""
    cy: float = 185.2157
    """Principal point y in pixels."""
    baseline: float = 0.54
    """Stereo baseline between the colour cameras cam2 and cam3, metres."""
    cam2_offset: float = 0.06
    """x offset of cam2 from cam0 (P2[0,3]/fx), metres."""
    step: float = 1.0
    """Vehicle travel per frame, metres."""
    frame_rate: float = 10.0
    """Frame rate used for times.txt, Hz."""
    image_noise: float = 2.0
    """Standard deviation of additive Gaussian sensor noise, 8-bit grey levels."""
    texture_strength: float = 1.0
    """Multiplier of procedural texture contrast (0 = flat colours)."""
    moving_cars: int = 1
    """Number of cars that move during the sequence (break the static-world assumption)."""
    calib_error_deg: float = 0.1
    """Rotation error, degrees, between the Tr written to calib.txt and the true lidar mount."""
    lidar_rings: int = 64
    """Lidar rings (HDL-64E: 64)."""
    lidar_fov_up: float = 2.0
    """Upper elevation of the lidar, degrees."""
    lidar_fov_down: float = -24.9
    """Lower elevation of the lidar, degrees."""
    lidar_azimuth_steps: int = 2048
    """Lidar samples per revolution."""
    lidar_max_range: float = 120.0
    """Lidar maximum range, metres."""
    lidar_range_noise: float = 0.02
    """Standard deviation of lidar range noise, metres."""
    lidar_dropout: float = 0.05
    """Fraction of lidar returns dropped at random."""


@dataclass
class StereoConfig:
    """Stereo matching of image_2/image_3 (meshedup.stereo, OpenCV StereoSGBM)."""

    num_disparities: int = 128
    """Disparity search range in pixels (multiple of 16)."""
    block_size: int = 5
    """SGBM matched block size, pixels (odd)."""
    p1_factor: int = 8
    """P1 = p1_factor * channels * block_size**2 (smoothness penalty, small changes)."""
    p2_factor: int = 32
    """P2 = p2_factor * channels * block_size**2 (smoothness penalty, large changes)."""
    uniqueness_ratio: int = 10
    """SGBM uniqueness ratio, percent."""
    speckle_window_size: int = 100
    """Speckle filter window, pixels (0 disables)."""
    speckle_range: int = 2
    """Speckle filter disparity range, pixels."""
    disp12_max_diff: int = 1
    """Left-right consistency tolerance, pixels (negative disables)."""
    lr_check: bool = True
    """Run an explicit right-to-left match and reject pixels that disagree."""
    min_depth: float = 1.0
    """Depths below this are invalid, metres."""
    max_depth: float = 60.0
    """Depths beyond this are invalid, metres."""
    workers: int = 1
    """Frame-level worker processes (results do not depend on it)."""


@dataclass
class FusionConfig:
    """TSDF fusion (meshedup.fusion, open3d ScalableTSDFVolume)."""

    voxel_length: float = 0.2
    """TSDF voxel size, metres (the paper's 0.2 m)."""
    sdf_trunc: float = 0.6
    """TSDF truncation distance, metres."""
    depth_max: float = 40.0
    """Camera depth integrated up to this distance, metres."""
    laser_depth_max: float = 80.0
    """Laser depth integrated up to this distance, metres."""
    laser_image_width: int = 1024
    """Width of each virtual laser depth image, pixels."""
    laser_image_height: int = 128
    """Height of each virtual laser depth image, pixels."""
    laser_views: int = 4
    """Virtual pinhole views that tile the lidar's azimuth around the sensor origin."""
    laser_stride: int = 1
    """open3d depth sampling stride for block allocation (1 so sparse depth allocates)."""
    camera_stride: int = 4
    """open3d depth sampling stride for the camera volume."""


@dataclass
class RenderConfig:
    """Feature rasterisation (meshedup.render)."""

    backend: str = "pyrender"
    """``pyrender`` (OpenGL) or ``raycast`` (open3d RaycastingScene, CPU)."""
    platform: str = "egl"
    """PyOpenGL platform for pyrender: ``egl`` (falls back to ``osmesa``) or ``osmesa``."""
    scales: list[float] = field(default_factory=lambda: [0.25, 0.5])
    """Image scales relative to the camera resolution."""
    znear: float = 0.1
    """Near clipping plane, metres."""
    zfar: float = 200.0
    """Far clipping plane, metres."""
    write_exr: bool = True
    """Also write one multi-channel EXR per frame and scale."""
    shard_frames: int = 16
    """Frames per zarr shard."""
    workers: int = 1
    """Frame-level worker processes (results do not depend on it)."""


@dataclass
class ModelConfig:
    """FCRN (meshedup.model): ResNet-50 encoder + up-projection decoder, CReLU."""

    width: float = 1.0
    """Channel width multiplier (1.0 = the paper's network)."""
    blocks: list[int] = field(default_factory=lambda: [3, 4, 6, 3])
    """Bottleneck blocks per ResNet stage (ResNet-50: 3, 4, 6, 3)."""
    crelu: bool = True
    """Concatenated ReLU on intermediate decoder layers."""


@dataclass
class TrainConfig:
    """Training (meshedup.train)."""

    scale: float = 0.25
    """Which feature scale the network is trained on."""
    epochs: int = 250
    """Epochs at learning rate ``lr``."""
    epochs_low: int = 50
    """Further epochs at learning rate ``lr_low``."""
    lr: float = 1e-4
    """Adam learning rate of the first phase."""
    lr_low: float = 1e-5
    """Adam learning rate of the second phase."""
    batch_size: int = 16
    """Crops per batch."""
    weight_decay: float = 1e-6
    """L2 weight decay."""
    crop_height: int = 64
    """Training crop height, pixels."""
    crop_width: int = 96
    """Training crop width, pixels."""
    crops_per_frame: int = 1
    """Random crops drawn from each training frame per epoch."""
    berhu_c: float = 0.2
    """BerHu threshold as a fraction of the batch's max absolute error."""
    seed: int = 0
    """Seed for weights, crops and shuffling."""
    num_workers: int = 0
    """DataLoader worker processes."""
    threads: int = 2
    """torch intra-op threads on CPU."""


@dataclass
class EvaluateConfig:
    """Evaluation (meshedup.metrics, pipeline.evaluate)."""

    scales: list[float] = field(default_factory=lambda: [0.25, 0.5])
    """Scales evaluated (must be rendered)."""
    depth_cap: float = 80.0
    """KITTI-style metrics ignore laser depths beyond this, metres."""
    thresholds: list[float] = field(default_factory=lambda: [1.25, 1.5625, 1.953125])
    """δ_k thresholds (1.25^k, k = 1, 2, 3)."""
    median_filter: int = 5
    """Kernel size of the median-filter reference corrector, pixels."""
    ablation: list[str] = field(
        default_factory=lambda: ["rgb", "invdepth", "area", "normal", "edge_ratio", "view_angle"]
    )
    """Feature groups disabled one at a time in the ablation."""
    reduced_features: list[str] = field(default_factory=lambda: ["rgb", "invdepth", "normal"])
    """Features kept by the fine-tuned reduced model (the paper's Table II)."""
    finetune_epochs: int = 2
    """Epochs of fine-tuning for the reduced model."""


@dataclass
class Params:
    """The whole ``params.yaml``."""

    profile: str = "cpu"
    """Profile merged over the base: a key of ``profiles`` (``cpu`` or ``paper``)."""
    profiles: dict[str, Any] = field(default_factory=dict)
    """Named partial overrides of the sections below."""
    folds: list[str] = field(default_factory=lambda: ["06", "05", "00"])
    """Leave-one-out folds, named by the held-out sequence (paper split 1, 2, 3)."""
    data: DataConfig = field(default_factory=DataConfig)
    synth: SynthConfig = field(default_factory=SynthConfig)
    stereo: StereoConfig = field(default_factory=StereoConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)


def _compose(path: Path, overrides: Sequence[str]) -> Any:
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException

    if not path.is_file():
        raise ConfigError(f"{path}: params file not found")
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(path.parent.resolve()), version_base=None):
            return compose(config_name=path.stem, overrides=list(overrides))
    except (HydraException, OmegaConfBaseException) as exc:
        raise ConfigError(f"{path}: {exc}") from exc
    finally:
        GlobalHydra.instance().clear()


def load_params(path: str | Path = "params.yaml", overrides: Sequence[str] = ()) -> Params:
    """Compose ``path`` (+ Hydra-style ``overrides``), apply its profile, validate, return typed.

    Raises:
        ConfigError: file missing, unknown key, wrong type or unknown profile; the message names
            the file and the key.
    """
    path = Path(path)
    raw = _compose(path, overrides)
    OmegaConf.set_struct(raw, False)
    profiles = raw.get("profiles") or {}
    profile = raw.get("profile", "cpu")
    if profile not in profiles and profile != "cpu":
        raise ConfigError(f"{path}: profile '{profile}' is not a key of 'profiles' ({list(profiles)})")
    schema = OmegaConf.structured(Params)
    try:
        merged = OmegaConf.merge(schema, raw)
        if profile in profiles and profiles[profile]:
            merged = OmegaConf.merge(merged, profiles[profile])
            # Command-line overrides win over the profile.
            merged = OmegaConf.merge(merged, OmegaConf.from_dotlist(
                [o.lstrip("+") for o in overrides if "=" in o and not o.startswith("~")]))
        params = OmegaConf.to_object(merged)
    except OmegaConfBaseException as exc:
        key = getattr(exc, "full_key", None)
        raise ConfigError(f"{path}: invalid key '{key}': {getattr(exc, 'msg', exc)}") from exc
    assert isinstance(params, Params)
    _check(params, path)
    return params


def _check(p: Params, path: Path) -> None:
    """Cross-field checks that types alone cannot express."""
    if p.data.source not in ("synthetic", "kitti"):
        raise ConfigError(f"{path}: data.source must be 'synthetic' or 'kitti', got '{p.data.source}'")
    if p.data.source == "kitti" and not p.data.kitti_root:
        raise ConfigError(f"{path}: data.source=kitti needs data.kitti_root")
    if p.render.backend not in ("pyrender", "raycast"):
        raise ConfigError(f"{path}: render.backend must be 'pyrender' or 'raycast', got '{p.render.backend}'")
    if p.render.platform not in ("egl", "osmesa"):
        raise ConfigError(f"{path}: render.platform must be 'egl' or 'osmesa', got '{p.render.platform}'")
    for fold in p.folds:
        if fold not in p.data.sequences:
            raise ConfigError(f"{path}: fold '{fold}' is not one of data.sequences {p.data.sequences}")
    if p.data.A <= 0:
        raise ConfigError(f"{path}: data.A must be > 0")


def to_dict(p: Params) -> dict[str, Any]:
    """Plain-dict view (for store attributes and model checkpoints)."""
    return OmegaConf.to_container(OmegaConf.structured(p), resolve=True)  # type: ignore[return-value]
