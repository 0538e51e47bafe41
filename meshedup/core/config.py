"""Typed configuration: one dataclass per section of ``params.yaml``.

``params.yaml`` is the only place a stage reads numbers from. It is composed with Hydra's
compose API (so command-line overrides use Hydra's grammar, e.g. ``train.lr=3e-4``), the
selected profile (``profile: cpu`` or ``paper``, from the ``profiles`` section) is merged on
top, and the result is validated against these dataclasses by OmegaConf: an unknown key or a
value of the wrong type raises :class:`ConfigError` naming the key.

``params.yaml`` is the only source of values: no field has a default in code, so a key missing
from the file is a :class:`ConfigError` naming it too, and code that needs settings
loads them (``load_params``) instead of constructing a section from defaults.

Each field carries a docstring with its unit and convention (nerfstudio style). Sections are
owned by the modules named in their docstring; add fields here, never numbers in code.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Sequence

from omegaconf import MISSING, OmegaConf
from omegaconf.errors import MissingMandatoryValue, OmegaConfBaseException

from meshedup.core.errors import InputError


class ConfigError(InputError):
    """A params file or override that does not match the schema."""


@dataclass
class KittiRawConfig:
    """One sequence read from a KITTI raw synced drive (meshedup.io.kitti_raw)."""

    drive: str = MISSING
    """The drive folder, ``<date>/<date>_drive_XXXX_sync`` (holds image_02, image_03,
    velodyne_points, oxts)."""
    calib_dir: Optional[str] = None
    """Folder of ``calib_cam_to_cam.txt``, ``calib_velo_to_cam.txt``, ``calib_imu_to_velo.txt``
    (None: the drive folder's parent, ``<date>/``, as KITTI unpacks)."""
    first: int = 0
    """First frame of the sequence, raw numbering (``image_02/data/<first>.png``)."""
    last: Optional[int] = None
    """Last frame, inclusive, raw numbering (None: the drive's last frame)."""
    step: int = 1
    """Take every ``step``-th frame of the range (1: all)."""


SOURCES = ("synthetic", "kitti", "kitti_raw")
"""Where a sequence can come from: generated, a KITTI odometry tree, a KITTI raw drive."""


@dataclass
class SequenceInput:
    """Where one sequence comes from (``data.inputs.<seq>``, or derived from ``data.source``).
    Paths may be relative to ``data.real_root``."""

    source: str = MISSING
    """One of SOURCES."""
    root: Optional[str] = None
    """``kitti``: the odometry tree (the folder holding ``sequences/`` and ``poses/``)."""
    seq: Optional[str] = None
    """``kitti``: the odometry sequence to read (None: the sequence's own name)."""
    drive: Optional[str] = None
    """``kitti_raw``: the drive folder, ``<date>/<date>_drive_XXXX_sync``."""
    calib_dir: Optional[str] = None
    """``kitti_raw``: folder of the ``calib_*.txt`` files (None: the drive folder's parent)."""
    first: int = 0
    """First frame (the source's numbering)."""
    last: Optional[int] = None
    """Last frame, inclusive (None: the source's last frame)."""
    step: int = 1
    """Take every ``step``-th frame of the range (1: all)."""
    camera_sdf_trunc: Optional[float] = None
    """This sequence's ``fusion.camera_sdf_trunc``, metres (None: ``fusion.camera_sdf_trunc``);
    :func:`sequence_fusion` gives a sequence's fusion settings."""


LASER_SUPPORT: tuple[str, ...] = ("none", "nearest_return")
"""Values of ``data.laser_support``."""

CAMERA_NEAR: tuple[str, ...] = ("none", "stereo_range")
"""Values of ``render.camera_near``."""


@dataclass
class DataConfig:
    """Where the sequences come from and which feature channels the network sees."""

    source: str
    """``synthetic`` (generate KITTI-layout sequences), ``kitti`` (read ``kitti_root``) or
    ``kitti_raw`` (convert the drives of ``kitti_raw``)."""
    kitti_root: Optional[str]
    """Root of a KITTI odometry tree (the folder holding ``sequences/`` and ``poses/``)."""
    kitti_raw: list[KittiRawConfig]
    """For ``source: kitti_raw``: one drive and frame range per entry of ``sequences``, in the
    same order (several entries may name the same drive with disjoint ranges)."""
    inputs: dict[str, SequenceInput]
    """Per-sequence sources: a sequence named here comes from its entry, whatever ``source``
    says, so synthetic, odometry and raw sequences can share one run (entries of sequences not
    in ``sequences`` are unused: a catalogue)."""
    inputs_step: Optional[int]
    """When set, the frame step of every ``inputs`` entry, whose own ``step`` is then unused: one
    override for all of them (``-S data.inputs_step=1``), since DVC's ``-S`` cannot address
    entries named ``13a`` or ``'09'`` (Hydra keys start with a letter). None: each entry's own."""
    real_root: Optional[str]
    """Folder that relative paths of ``inputs`` start from (the real KITTI data, kept outside
    the repository); None: relative to the working directory."""
    sequences: list[str]
    """Every sequence the data stages build (two digits as in KITTI, or any name of letters and
    digits), the real drive of ``realism.sequence`` included: it goes through the same stages but
    is never trained on (:func:`training_sequences`)."""
    A: float
    """Inverse-depth scale: inverse depth is A/d with d in metres (A = 1 gives 1/m)."""
    laser_support: str
    """Which laser-mesh surfaces are targets (the ground-truth mask; training and scoring both
    read it): ``none`` every one (the paper); ``nearest_return`` not those nearer than the
    sequence's nearest Velodyne return in image_2, less one ``fusion.voxel_length``: the laser
    measured nothing there, so such a surface is a fusion artefact
    (meshedup.targets.groundtruth.nearest_return)."""
    features: list[str]
    """Feature groups fed to the network, by name (see meshedup.core.channels.FEATURES)."""


@dataclass
class SynthLidarConfig:
    """Spinning lidar of the synthetic generator (meshedup.synth.lidar).

    params.yaml sets a 128-ring sensor of +-22.5 degrees (Ouster OS1-128-like) so the reference
    sees the whole camera field of view (+-14.5 degrees vertically). KITTI's Velodyne HDL-64E is
    ``rings=64 fov_up=2.0 fov_down=-24.9``: its +2 degrees cannot see façades above about 3 m,
    which the cameras see (README, "Reconstruction")."""

    rings: int
    """Lidar rings, evenly spaced in elevation between fov_down and fov_up."""
    fov_up: float
    """Upper elevation of the lidar, degrees."""
    fov_down: float
    """Lower elevation of the lidar, degrees."""
    azimuth_steps: int
    """Lidar samples per revolution (full 360 degrees)."""
    min_range: float
    """Returns closer than this are discarded (the car itself), metres."""
    max_range: float
    """Lidar maximum range, metres."""
    range_noise: float
    """Standard deviation of Gaussian lidar range noise, metres."""
    dropout: float
    """Fraction of lidar returns dropped at random."""
    offset: list[float]
    """Position of the velodyne origin in the cam0 frame (x right, y down, z forward), metres
    (KITTI: about 8 cm above and 27 cm behind cam0). Axes: velodyne x forward, y left, z up."""


@dataclass
class SynthVehicleConfig:
    """Ego-vehicle trajectory along the street (meshedup.synth.trajectory)."""

    cam0_height: float
    """Height of cam0 above the road, metres (KITTI: 1.65)."""
    step_jitter: float
    """Relative standard deviation of the travel per frame (fraction of synth.step)."""
    lateral_wobble: float
    """Amplitude of the slow lateral drift inside the lane, metres."""
    yaw_wobble: float
    """Amplitude of the slow heading wobble about the road tangent, degrees."""
    pitch_roll: float
    """Amplitude of slow pitch and roll oscillations (suspension), degrees."""
    wobble_period: list[float]
    """[min, max] period of the wobbles along the road, metres."""
    segment_length: list[float]
    """[min, max] length of a road segment of constant curvature, metres."""
    curve_radius: list[float]
    """[min, max] radius of a curved segment, metres."""
    straight_prob: float
    """Probability that a road segment is straight."""
    centreline_step: float
    """Arc-length sampling of the road centreline (poses interpolate it), metres."""


@dataclass
class SynthSceneConfig:
    """Street layout and procedural textures (meshedup.synth.scene, meshedup.synth.textures).

    ``[min, max]`` pairs are ranges that each object draws uniformly from (per sequence seed).
    """

    margin_behind: float
    """Street built this far behind the first pose, metres."""
    margin_ahead: float
    """Street built this far beyond the last pose, metres."""
    lanes: int
    """Driving lanes (the ego vehicle drives in the right one)."""
    lane_width: float
    """Width of one driving lane, metres."""
    parking_width: float
    """Parking strip on each side between the outer lane line and the curb, metres."""
    curb_height: float
    """Curb (and sidewalk) height above the road, metres."""
    curb_width: float
    """Curb stone width, metres."""
    sidewalk_width: list[float]
    """[min, max] sidewalk width per side, metres."""
    yard_depth: float
    """Ground (yard) built from the sidewalk's outer edge outwards, metres."""
    setback: list[float]
    """[min, max] distance of a facade behind the sidewalk's outer edge, metres."""
    building_length: list[float]
    """[min, max] facade length along the street, metres."""
    building_height: list[float]
    """[min, max] building height, metres."""
    building_depth: list[float]
    """[min, max] building depth away from the street, metres."""
    building_gap: list[float]
    """[min, max] gap between neighbouring buildings, metres."""
    floor_height: list[float]
    """[min, max] storey height, metres."""
    window_width: list[float]
    """[min, max] window width, metres."""
    window_height: list[float]
    """[min, max] window height, metres."""
    pier_min: float
    """Minimum wall width between two windows, metres."""
    sill_height: float
    """Window sill height above a storey's floor, metres."""
    door_width: float
    """Door width, metres."""
    door_height: float
    """Door height, metres."""
    relief_depth: float
    """Depth of window and door recesses behind the facade, metres."""
    cornice: float
    """Cornice protrusion and height at the roof line, metres."""
    fence_prob: float
    """Probability that a building's yard has a slatted fence along the sidewalk."""
    fence_height: list[float]
    """[min, max] fence height, metres."""
    fence_post_spacing: float
    """Distance between fence posts, metres."""
    slat_width: float
    """Width of one fence slat, metres."""
    slat_gap: float
    """Gap between fence slats, metres."""
    slat_depth: float
    """Thickness of a fence slat, metres."""
    car_spacing: list[float]
    """[min, max] free space between parked cars, metres."""
    car_length: list[float]
    """[min, max] car length, metres."""
    car_width: list[float]
    """[min, max] car width, metres."""
    car_height: list[float]
    """[min, max] car height, metres."""
    wheel_radius: float
    """Car wheel radius, metres."""
    moving_car_speed: list[float]
    """[min, max] speed of a moving car, metres per frame."""
    moving_car_start: list[float]
    """[min, max] distance ahead of the first pose where a moving car starts, metres."""
    pole_spacing: list[float]
    """[min, max] distance between street-light poles along one side, metres."""
    pole_height: list[float]
    """[min, max] pole height, metres."""
    pole_radius: float
    """Pole radius, metres."""
    tree_spacing: list[float]
    """[min, max] distance between trees along one side, metres."""
    trunk_height: list[float]
    """[min, max] tree trunk height below the crown, metres."""
    trunk_radius: list[float]
    """[min, max] tree trunk radius, metres."""
    crown_radius: list[float]
    """[min, max] tree crown radius, metres."""
    bush_prob: float
    """Probability of bushes in a building's yard."""
    bush_radius: list[float]
    """[min, max] bush radius, metres."""
    blob_roughness: float
    """Radial noise of tree crowns and bushes, fraction of the radius."""
    blob_subdivisions: int
    """Icosphere subdivisions of crowns and bushes."""
    cylinder_segments: int
    """Segments around poles, trunks and wheels."""
    strip_step: float
    """Sampling step of road, curb and sidewalk strips along the street, metres."""
    texture_px: int
    """Side of the square texture images, pixels."""
    texture_tile: float
    """Side of one texture tile on a surface, metres."""
    road_texel: float
    """Road texture resolution, metres per texel."""
    dash_length: float
    """Length of a centre-line dash, metres."""
    dash_period: float
    """Centre-line dash period along the street (dash + gap), metres."""
    line_width: float
    """Lane-marking width, metres."""
    brick_size: list[float]
    """[length, height] of one brick course unit on brick facades, metres."""
    paving_slab: float
    """Side of a square sidewalk slab, metres."""
    panel_size: float
    """Side of a square concrete facade panel, metres."""
    wall_tints: list[list[float]]
    """Facade colour multipliers (sRGB 0..1) a building draws from."""
    car_tints: list[list[float]]
    """Car paint colour multipliers (sRGB 0..1) a car draws from."""
    glass_tint: list[float]
    """Colour multiplier of windows (sRGB 0..1)."""
    pole_tint: list[float]
    """Colour multiplier of street-light poles (sRGB 0..1)."""
    fence_tint: list[float]
    """[min, max] of each channel of a fence's colour multiplier (sRGB 0..1)."""
    car_clearance: float
    """Car ground clearance (underside of the body above the road), metres."""
    car_belt: float
    """Height of the window line as a fraction of the body above the clearance."""
    car_cabin: list[float]
    """[rear, front] end of the cabin along the car, fractions of its length from its centre."""
    car_cabin_inset: float
    """Cabin inset from each body side, fraction of the car width."""
    tyre_width: float
    """Tyre width, metres."""
    axle_inset: float
    """Distance of each axle from its car end, in wheel radii."""
    pole_curb_offset: float
    """Distance of poles from the curb's sidewalk edge, metres."""
    pole_arm: list[float]
    """[length, thickness] of the lamp arm over the road, metres."""
    tree_edge_offset: float
    """Distance of tree trunks from the sidewalk's outer edge (at most a third of it), metres."""
    fence_rails: list[float]
    """Heights of the fence's horizontal rails, fractions of the fence height."""
    rail_height: float
    """Height of a fence rail, metres."""


@dataclass
class SynthLightingConfig:
    """Sun, ambient light and sky of the synthetic cameras (meshedup.synth.camera)."""

    sun_elevation: list[float]
    """[min, max] sun elevation, degrees (azimuth uniform)."""
    sun_intensity: list[float]
    """[min, max] sun irradiance on a surface facing it, linear fraction of full white."""
    ambient: list[float]
    """[min, max] ambient (sky) irradiance, linear fraction of full white."""
    sky_rgb: list[float]
    """Mean sky (background) colour, linear 0..1 RGB."""
    sky_jitter: float
    """Uniform jitter of each sky channel per sequence, 0..1."""


@dataclass
class SynthConfig:
    """Synthetic street generator (meshedup.synth). Distances in metres, angles in degrees."""

    frames: int
    """Frames per sequence."""
    seeds: dict[str, int]
    """Random seed per sequence name (these take precedence over ``seed_base``)."""
    seed_base: int
    """Seed of a numeric sequence name not in ``seeds``: ``seed_base + int(name)`` (``07`` ->
    ``seed_base + 7``), so a sequence can be added from the command line (Hydra's override
    grammar rejects a key such as ``synth.seeds.07``). A non-numeric name not in ``seeds`` is an
    error, and so are two sequences of ``data.sequences`` with the same seed."""
    image_width: int
    """Image width in pixels (KITTI 00: 1241)."""
    image_height: int
    """Image height in pixels (KITTI 00: 376)."""
    focal: float
    """Focal length fx = fy in pixels (KITTI 00)."""
    cx: float
    """Principal point x in pixels (pixel centres at integers)."""
    cy: float
    """Principal point y in pixels (pixel centres at integers)."""
    baseline: float
    """Stereo baseline between the colour cameras cam2 and cam3, metres."""
    grey_baseline: float
    """Stereo baseline between the grey cameras cam0 and cam1, metres (cam1 right of cam0)."""
    cam2_offset: float
    """x offset of cam2 from cam0 (P2[0,3]/fx), metres; cam2's centre is at -cam2_offset."""
    znear: float
    """Near clipping plane of the camera renders, metres."""
    zfar: float
    """Far clipping plane of the camera renders, metres."""
    step: float
    """Vehicle travel per frame, metres."""
    frame_rate: float
    """Frame rate used for times.txt, Hz."""
    image_noise: float
    """Standard deviation of additive Gaussian sensor noise, 8-bit grey levels."""
    texture_strength: float
    """Multiplier of procedural texture contrast (0 = flat colours)."""
    moving_cars: int
    """Number of cars that move during the sequence (break the static-world assumption)."""
    calib_error_deg: float
    """Rotation error, degrees, between the Tr written to calib.txt and the true lidar mount."""
    stereo_yaw_deg: float
    """Rectification error: a yaw of the right colour camera, degrees, that calib.txt does not
    record; positive makes every disparity smaller by about ``focal * tan(yaw)`` pixels
    (surfaces appear farther; meshedup.synth.generate.rectification_error)."""
    stereo_yaw_spread_deg: float
    """Domain randomisation of the rectification error: each sequence's yaw is ``stereo_yaw_deg
    + spread * u``, ``u`` uniform in [-1, 1] drawn from the sequence's seed, so the sequences
    carry different inverse-depth biases, as real drives do (docs/kitti.md, "Domain
    randomisation"); 0 (the default): every sequence at ``stereo_yaw_deg``. Must be >= 0."""
    png_compression: int
    """zlib level (0-9) of the written PNGs: 1 encodes ~3x faster than 6, files ~15% larger."""
    lidar: SynthLidarConfig
    vehicle: SynthVehicleConfig
    scene: SynthSceneConfig
    lighting: SynthLightingConfig


@dataclass
class StereoConfig:
    """Stereo matching of image_2/image_3 (meshedup.recon.stereo, OpenCV StereoSGBM)."""

    num_disparities: int
    """Disparity search range in pixels (multiple of 16)."""
    block_size: int
    """SGBM matched block size, pixels (odd)."""
    p1_factor: int
    """P1 = p1_factor * channels * block_size**2 (smoothness penalty, small changes)."""
    p2_factor: int
    """P2 = p2_factor * channels * block_size**2 (smoothness penalty, large changes)."""
    uniqueness_ratio: int
    """SGBM uniqueness ratio, percent."""
    speckle_window_size: int
    """Speckle filter window, pixels (0 disables)."""
    speckle_range: int
    """Speckle filter disparity range, pixels."""
    disp12_max_diff: int
    """Left-right consistency tolerance, pixels (negative disables)."""
    lr_check: bool
    """Run an explicit right-to-left match and reject pixels that disagree."""
    min_depth: float
    """Depths below this are invalid, metres."""
    max_depth: float
    """Depths beyond this are invalid, metres."""
    workers: int
    """Frame-level worker processes (results do not depend on it)."""
    mode: str
    """OpenCV SGBM mode: ``sgbm`` (5 paths), ``sgbm_3way`` (3 paths, faster) or ``hh`` (8 paths)."""
    shard_frames: int
    """Frames per zarr shard of the output depth array."""


@dataclass
class FusionConfig:
    """TSDF fusion (meshedup.recon.fusion, open3d ScalableTSDFVolume)."""

    voxel_length: float
    """TSDF voxel size, metres (the paper's 0.2 m)."""
    sdf_trunc: float
    """TSDF truncation distance of the laser volume, metres."""
    camera_sdf_trunc: float
    """TSDF truncation distance of the camera volume, metres. Wider than the laser's: stereo depth
    noise grows with depth squared (about 0.5 m at 25 m on KITTI), and with a truncation below the
    noise, few frames per voxel leave no zero crossing, so the camera mesh has holes (README,
    "Camera-mesh completeness")."""
    depth_max: float
    """Camera depth integrated up to this distance, metres (params.yaml sets it equal to
    ``laser_depth_max``, so the camera mesh has no holes that the configuration alone makes)."""
    laser_depth_max: float
    """Laser returns integrated up to this range, metres (beyond the camera's ``depth_max`` so
    the laser mesh covers all the camera mesh has; farther returns are sparse and slow)."""
    laser_min_depth: float
    """Laser returns closer than this (the vehicle itself) are dropped, metres."""
    laser_views: int
    """Virtual pinhole depth images per scan, side by side in azimuth around the sensor's z axis,
    centred on the sensor's forward (x) axis."""
    laser_view_fov_deg: float
    """Horizontal field of view of each virtual laser view, degrees (views x fov = 360 covers all)."""
    laser_fov_up_deg: float
    """Highest lidar elevation the virtual views must cover, degrees (HDL-64E: +2; the synthetic
    default sensor: +22.5). Covering more than the sensor costs only empty pixels, so one value
    serves both."""
    laser_fov_down_deg: float
    """Lowest lidar elevation the virtual views must cover, degrees (HDL-64E: -24.9)."""
    laser_pixel_deg_x: float
    """Azimuth size of a virtual-view pixel at the view centre, degrees: the lidar's azimuth step
    (HDL-64E 360/2048 = 0.18), so a pixel holds about one return. Coarser pixels leave fewer
    empty pixels but bias grazing surfaces (one return's depth stands for the whole footprint)."""
    laser_pixel_deg_y: float
    """Elevation size of a virtual-view pixel at the view centre, degrees: the lidar's ring
    spacing (HDL-64E 26.9/63 = 0.43; the synthetic default 45/127 = 0.35, used for both: an
    HDL-64E scan then leaves about one empty row in five, which TSDF integration ignores)."""
    laser_stride: int
    """open3d depth sampling stride for block allocation (1 so sparse depth allocates)."""
    camera_stride: int
    """open3d depth sampling stride for the camera volume."""
    carve_views: int
    """Free-space carving (meshedup.recon.carving): a mesh vertex that at least this many of the
    integrated views saw through (measured a surface beyond it by more than the mesh's
    truncation), and more than ``carve_ratio`` times the views that measured it, is removed (the
    trail of a moving object, which the TSDF does not carve). 0 = no carving."""
    carve_ratio: float
    """Free-space carving: views seeing through a vertex must exceed this times the views that
    see it (1 = a majority)."""
    volume_unit_resolution: int
    """Voxels per side of an open3d volume unit (block)."""
    prefetch: int
    """Frames read and prepared ahead in a background thread while the volume integrates
    (0 = none; results do not depend on it)."""
    quality_pixel_stride: int
    """Quality vs truth: true depth is ray cast at every n-th pixel of cam2 (both axes)."""
    quality_sample_voxel: float
    """Quality vs truth: camera-visible true surface points are thinned to one per voxel of this
    size, metres, so near surfaces do not dominate completeness."""
    completeness_tol: float
    """Quality vs truth: a true surface point is complete when a mesh lies within this, metres."""
    ratio_threshold: float
    """Quality vs truth: a stereo pixel is an outlier when max(d/d_true, d_true/d) exceeds this."""
    preview_frame: float
    """Preview PNG viewpoint: the cam2 pose at this fraction of the sequence."""
    preview_back: float
    """Preview viewpoint moved this far backwards from that cam2 pose, metres."""
    preview_up: float
    """Preview viewpoint raised this far above that cam2 pose, metres."""
    preview_pitch_deg: float
    """Preview camera pitched down by this angle, degrees."""
    preview_width: int
    """Preview PNG width, pixels."""
    preview_height: int
    """Preview PNG height, pixels."""
    preview_focal: float
    """Preview camera focal length, pixels."""
    preview_zfar: float
    """Preview camera far plane, metres."""


@dataclass
class RenderConfig:
    """Feature rasterisation (meshedup.render)."""

    backend: str
    """``pyrender`` (OpenGL) or ``raycast`` (open3d RaycastingScene, CPU)."""
    platform: str
    """PyOpenGL platform for pyrender: ``egl`` (falls back to ``osmesa``) or ``osmesa``."""
    scales: list[float]
    """Image scales relative to the camera resolution."""
    znear: float
    """Near clipping plane, metres."""
    camera_near: str
    """The camera mesh's near clipping plane: ``none`` is ``znear``; ``stereo_range`` the
    stereo's nearest measurable depth, focal x baseline / ``stereo.num_disparities`` (3.0 m on
    KITTI), less one ``fusion.voxel_length``: a camera-mesh surface nearer than that in a view
    was not measured from it; it was fused from other frames, on real drives mostly a car that
    drove ahead smeared along the road (meshedup.render.sequence.camera_znear)."""
    zfar: float
    """Far clipping plane, metres."""
    write_exr: bool
    """Also write one multi-channel EXR per frame and scale."""
    shard_frames: int
    """Frames per zarr shard."""
    workers: int
    """Frame-level worker processes (results do not depend on it)."""


@dataclass
class ModelConfig:
    """FCRN (meshedup.learn.model): ResNet-50 encoder + up-projection decoder, CReLU."""

    width: float
    """Channel width multiplier (1.0 = the paper's network)."""
    blocks: list[int]
    """Bottleneck blocks per ResNet stage (ResNet-50: 3, 4, 6, 3)."""
    crelu: bool
    """Concatenated ReLU on intermediate decoder layers."""
    refine: int
    """Channels of the full-resolution refinement head on [decoder output, input] (0 = none,
    the paper's network; see meshedup.learn.model)."""
    skips: bool
    """Encoder-to-decoder skip connections (U-Net style, 1x1 projections added to the
    up-projection outputs at strides 16, 8, 4, 2; not in the paper; see meshedup.learn.model)."""
    prior: str
    """Simple method the network corrects: a filler (FILLER_NAMES), a one-number reference
    (LEARNT_REFERENCE_NAMES: ``shifted``, ``guided`` or ``guided_fill``, its offset the training
    sequences' checked median camera-surface Δgt at ``train.scale``) or ``none`` (the paper). With one, the network also
    sees the filled inverse depth and the hole mask, and predicts the residual error of the
    filled depth: Δ* = A/d_c - filled + r, so an output r = 0 (or a model that falls back or
    abstains) equals that method (meshedup.learn.prior)."""
    abstain: str
    """What a model ships where its gate abstains and where it falls back: ``prior`` (the method
    it corrects, the default) or another method of the same kinds, for example ``guided_fill``
    under a ``guided`` prior, so that a network correcting the smoothed reference leaves the
    camera surface as the unsmoothed one where it is not confident (meshedup.learn.prior). A
    one-number reference here needs one as the prior (they share its offset)."""
    relative: bool
    """With a prior: the residual is relative to the filled inverse depth, r = filled * output
    (meshedup.learn.prior); needs ``prior`` other than ``none``."""
    confidence: bool
    """A second output channel, the per-pixel confidence: log b of a Laplace distribution of the
    residual's error, trained by its likelihood on the detached residual and decoder features
    (the correction itself is trained as without it; meshedup.learn.model). It gates the
    correction (``train.gate``) and gives the sparsification curve and ``meshedup correct``'s
    confidence."""


@dataclass
class TrainConfig:
    """Training (meshedup.learn.train)."""

    scale: float
    """Which feature scale the network is trained on."""
    per_scale: bool
    """Also train one network at every other evaluated scale (``evaluate.scales`` that the
    training stores hold), each as the ``scale`` one (same schedule, seed, gate rule) on that
    scale's frames, shipped in the same ``model.pt`` and applied at its own scale (the paper
    trains per scale); false: the ``scale`` network at every scale."""
    outlier_ratio: float
    """Training targets (and the validation score) leave out camera-surface pixels whose camera
    and laser depths differ by more than this factor (1.953125 = the δ3 threshold); 0 = none.
    Evaluation always scores every valid pixel (meshedup.learn.data.SequenceFrames)."""
    fallback: bool
    """A trained network that does not beat its prior on the validation frames (RMSE lower, δ1
    and camera-surface δ1 not lower than the prior's) with any gate of ``gate`` ships as its
    prior instead: ``model.pt`` says so and predicts the prior's correction
    (meshedup.learn.validation.choose_gate)."""
    gate: list[float]
    """With ``model.confidence``: candidate k of the gate that applies the correction only where
    it is larger than k times its expected error, |r| > k b (elsewhere the prior's correction
    stands: the camera surface as it is, holes as the filler fills them). The k with the lowest
    validation RMSE among those that beat the prior is chosen on the validation frames of the
    training sequences and stored in ``model.pt`` (0 = the network everywhere;
    meshedup.learn.predict.gate)."""
    gate_on: str
    """What ``gate`` and ``fallback`` are chosen on: ``frames`` (the last ``val_fraction`` of each
    training sequence's frames, scored by the shipped network) or ``sequences`` (cross-validation
    over the training sequences: each is held out in turn, a network trained as this one on the
    others and scored on all of its frames; the scores pooled over them choose k and the
    fallback for the shipped network, trained on all of them). ``sequences`` needs two or more
    training sequences and trains one more network per training sequence
    (meshedup.learn.train.cross_validate)."""
    epochs: int
    """Epochs at learning rate ``lr``."""
    epochs_low: int
    """Further epochs at learning rate ``lr_low``."""
    lr: float
    """Adam learning rate of the first phase."""
    lr_low: float
    """Adam learning rate of the second phase."""
    batch_size: int
    """Crops per batch."""
    weight_decay: float
    """L2 weight decay."""
    crop_height: int
    """Training crop height, pixels."""
    crop_width: int
    """Training crop width, pixels."""
    crops_per_frame: int
    """Random crops drawn from each training frame per epoch."""
    loss: str
    """What trains the correction: ``berhu`` (the paper's reverse Huber loss, quadratic beyond
    ``berhu_c``; the confidence channel, if any, learns its Laplace scale from the detached
    residual beside it) or ``laplace`` (needs ``model.confidence``: the heteroscedastic Laplace
    likelihood ``|r| / b + log b`` trains both, so each pixel's pull on the correction is
    weighted by its learnt confidence 1/b, an L1 loss that large disagreements cannot dominate)."""
    berhu_c: float
    """BerHu threshold as a fraction of the batch's max absolute error."""
    seed: int
    """Seed for weights, crops and shuffling."""
    members: int
    """Networks trained per model and averaged into one corrector (a deep ensemble): member i
    is trained as a single network with seed ``seed * members + i`` (so seeds 0, 1, 2 with
    ``members: 3`` give the members 0-2, 3-5 and 6-8); per pixel the correction is the
    members' mean and its confidence the scale of the mixture of their Laplace distributions,
    lower where members disagree; gate and fallback are chosen for the average
    (meshedup.learn.model.Ensemble). 1 = one network."""
    num_workers: int
    """DataLoader worker processes."""
    threads: int
    """torch intra-op threads on CPU."""
    val_fraction: float
    """Fraction of each training sequence's frames (its last frames) held back for validation."""
    hflip: bool
    """Random horizontal mirror of training crops (normal.X changes sign)."""
    cache_mb: float
    """Read a training sequence into memory when its selected frames need at most this, MiB."""
    infer_batch: int
    """Full frames per forward pass at validation and inference."""
    device: str
    """``auto`` (CUDA if present, else CPU), ``cpu`` or ``cuda``."""


@dataclass
class EvaluateConfig:
    """Evaluation (meshedup.depth.metrics, pipeline.evaluate)."""

    scales: list[float]
    """Scales evaluated (must be rendered)."""
    depth_cap: float
    """KITTI-style metrics ignore laser depths beyond this, metres."""
    thresholds: list[float]
    """δ_k thresholds (1.25^k, k = 1, 2, 3)."""
    median_filter: int
    """Kernel size of the median-filter reference corrector, pixels."""
    ablation: list[str]
    """Feature groups disabled one at a time in the ablation."""
    reduced_features: list[str]
    """Features kept by the fine-tuned reduced model (the paper's Table II)."""
    finetune_epochs: int
    """Epochs of fine-tuning for the reduced model."""
    range_edges: list[float]
    """Laser-depth bin edges of the per-range error (plot), metres, increasing."""
    batch_frames: int
    """Frames per forward pass at evaluation (results do not depend on it)."""
    channels_last: bool
    """Serve the trained network in channels-last (NHWC) memory (evaluation, fine-tune scoring,
    ``meshedup correct``): the same function up to float rounding (|ΔΔ*| < 1e-6 A/m). On this
    project's 2-core CPU it never made the cpu profile's forward pass slower than NCHW and often
    faster (oneDNN runs its narrow full-resolution layers better in NHWC), while for the paper's
    wide network it was faster in some runs and much slower in others, so ``profiles.paper``
    serves NCHW (not measured on a GPU). ``bench/bench_eval.py`` times both formats in one run,
    so other hardware can choose; the README gives the ranges measured."""
    shard_frames: int
    """Frames per zarr shard of the prediction store."""
    figure_frames: int
    """Frames drawn as figures, evenly spaced over the held-out sequence (no picking)."""
    timing_repeats: int
    """Timed single-frame forward passes after one warm-up; the median is reported."""
    timing_scale: float
    """Scale of the timed frame (0.5 = the paper's "half-size KITTI image")."""
    realism_delta1: list[float]
    """Band [low, high] the uncorrected baseline δ1 should sit in to be as hard as the paper's KITTI
    data (report check only; never used to tune anything)."""
    target_rmse_gain: float
    """Relative RMSE improvement the paper reports (10 %), fraction; report check only."""
    bootstrap_samples: int
    """Resamples of the paired bootstrap over frames (network against the strongest reference,
    meshedup.depth.bootstrap), >= 100."""
    bootstrap_seed: int
    """Seed of the bootstrap's resampling (the intervals are reproducible)."""
    bootstrap_level: float
    """Confidence level of the bootstrap's percentile intervals (0.95: 95 %)."""
    sparsification: list[float]
    """Shares of X removed, least-confident first, for the confidence's sparsification curve
    (meshedup.depth.sparsification; increasing, in [0, 1))."""


@dataclass
class RemeshConfig:
    """Re-fusion of corrected inverse depth into meshes and their scores (meshedup.eval.remesh,
    meshedup.eval.mesh_metrics; stage ``remesh@<fold>``, at ``train.scale``, camera-mesh TSDF settings
    of ``fusion``)."""

    fill_max_px: float
    """A camera-hole pixel that a filler or the corrector fills is integrated only within this
    distance of a camera-surface pixel, pixels at the training scale (Euclidean); farther fills
    (open sky, gaps above roofs) are dropped. Uses neither laser nor truth."""
    depth_stride: int
    """Depth sampling stride of the re-fusion volumes (block allocation; 1 = every pixel, the
    training-scale images are small)."""
    taus: list[float]
    """F-score thresholds, metres (Tanks and Temples)."""
    sample_spacing: float
    """Surface sampling spacing for the metrics, metres: meshes get one sample per spacing² of
    area, the reference's seen part one point per spacing voxel (Tanks and Temples uses tau/2;
    one spacing serves every tau, see meshedup.eval.mesh_metrics)."""
    seed: int
    """Seed of the surface sampling and of the picture's point subsampling."""
    error_cap: float
    """Top of the error colour scale of errors/<mesh>.ply and errors.png, metres."""
    figure_points: int
    """At most this many surface samples per mesh drawn in errors.png."""


FILLER_NAMES: tuple[str, ...] = ("nearest", "inpaint", "ipbasic")
"""Names of the non-learnt fillers (meshedup.depth.fillers.FILLERS holds their functions); the
config checks names against this list, so it does not import the fillers."""

LEARNT_REFERENCE_NAMES: tuple[str, ...] = ("shifted", "guided", "guided_fill")
"""Names of the one-number references (meshedup.depth.shift): the camera surface shifted by the
training sequences' surface offset, filled (``shifted``), then colour-guided smoothed everywhere
(``guided``) or in the holes only, the shifted surface kept (``guided_fill``). Usable as
``model.prior`` too (the offset is learnt from the training stores)."""


@dataclass
class ReferencesConfig:
    """Non-learnt hole fillers (meshedup.depth.fillers), scored beside the network and usable as the
    network's prior (``model.prior``). Each fills only camera-mesh holes (inverse depth 0) and
    keeps the surface pixels as they are."""

    fillers: list[str]
    """Fillers scored by the evaluation, in report order."""
    inpaint_radius: float
    """OpenCV inpainting (Navier-Stokes) neighbourhood radius, pixels."""
    ipbasic_max_depth: float
    """IP-Basic inverts depth as ``max_depth - d`` so that dilation prefers near surfaces, metres."""
    ipbasic_dilate: int
    """IP-Basic step 1: diamond dilation kernel size, pixels (odd)."""
    ipbasic_close: int
    """IP-Basic step 2: morphological closing kernel size, pixels."""
    ipbasic_small_fill: int
    """IP-Basic step 3: small-hole fill by dilation, kernel size, pixels."""
    ipbasic_large_fill: int
    """IP-Basic step 5: large-hole fill by dilation, kernel size, pixels."""
    ipbasic_median: int
    """IP-Basic step 6: median blur of the filled pixels, kernel size, pixels (odd)."""
    ipbasic_extend_top: bool
    """IP-Basic step 4: extend each column's top-most surface value up to the image top."""
    shift_filler: str
    """Filler of the ``shifted`` and ``guided`` references (meshedup.depth.shift): the camera
    surface shifted by the training sequences' median surface Δgt, its holes filled by this."""
    guided_radius: int
    """``guided`` reference: guided-filter window radius, pixels (>= 1)."""
    guided_eps: float
    """``guided`` reference: guided-filter regularisation, grey-level units squared (grey in 0..1)."""
    offset_check: list[float]
    """Leave-one-sequence-out check of the surface offset: candidate shares of the training
    sequences' median surface Δgt, largest first; the offset is the first share whose shift, learnt
    without a training sequence, lowers the camera-surface δ1 of none of them (none passing: 0;
    ``[]``: the median unchecked; fewer than two training sequences: the median, unchecked)."""


@dataclass
class RealismConfig:
    """Synthetic against real statistics and transfer to real data (meshedup.eval.realism, stage
    ``realism``): a KITTI raw drive, the sequence ``sequence``, goes through the same stages as
    the training data, its camera-mesh error statistics are compared with the training
    sequences' (at the models' scale), and every fold's model is scored on it."""

    sequence: str
    """Name of the real drive's sequence. Listed in ``data.sequences`` (as the realism stage
    needs), the data stages build it like every other sequence (from ``drive``, not from
    ``data.inputs`` or ``data.source``); it is never a training sequence nor a fold."""
    drive: str
    """KITTI raw synced drive folder (``<date>/<date>_drive_XXXX_sync``), relative to the project
    root or absolute; the default is the 3-frame real snippet kept in ``tests/data/kitti_raw``."""
    calib_dir: Optional[str]
    """Folder of the drive's three calibration files (None: the drive folder's parent)."""
    first: int
    """First frame, raw numbering."""
    last: Optional[int]
    """Last frame, inclusive (None: the drive's last)."""
    camera_sdf_trunc: float
    """``fusion.camera_sdf_trunc`` for the real drive's sequence, metres (its grazing road needs a wider
    camera truncation than the synthetic default, README "Camera-mesh completeness"); every
    other setting is the training data's."""
    spread: list[float]
    """Lower and upper quantile of the real drive's per-frame values: a training-data statistic
    (the median of its per-frame values) is "within" when it lies between them."""
    edge_ratio: float
    """A depth edge: a laser-surface pixel whose 4-neighbour's laser depth differs by more than
    this ratio."""
    edge_px: int
    """Pixels within this many pixels (dilation steps) of a depth edge count as "near an edge"."""
    delta_edges: list[float]
    """Bin edges of the Δgt histogram on camera-surface pixels, 1/m (A divided out; values
    outside fall in the first or last bin)."""


@dataclass
class Params:
    """The whole ``params.yaml``."""

    profile: str
    """Profile merged over the base: a key of ``profiles`` (``cpu`` or ``paper``)."""
    profiles: dict[str, Any]
    """Named partial overrides of the sections below."""
    folds: list[str]
    """Leave-one-out folds, named by the held-out sequence (paper split 1, 2, 3)."""
    seed_spread: list[int]
    """Further training seeds for the spread over seeds (stage ``seeds``): every fold is trained
    again with each of these, otherwise as ``train``, and scored beside the shipped model (whose
    seed is ``train.seed``); the report and ``data/metrics`` give mean ± sd over all of them.
    Empty: one seed, no spread. Top level, not under ``train``, so that setting it reruns only the
    extra trainings and not the shipped models'."""
    data: DataConfig
    synth: SynthConfig
    stereo: StereoConfig
    fusion: FusionConfig
    render: RenderConfig
    model: ModelConfig
    train: TrainConfig
    evaluate: EvaluateConfig
    references: ReferencesConfig
    remesh: RemeshConfig
    realism: RealismConfig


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
        ConfigError: file missing, unknown key, missing key (every field comes from the file),
            wrong type or unknown profile; the message names the file and the key.
    """
    path = Path(path)
    raw = _compose(path, overrides)
    OmegaConf.set_struct(raw, False)
    profiles = raw.get("profiles") or {}
    profile = raw.get("profile")  # None: reported below as the missing key 'profile'
    if profile is not None and profile not in profiles and profile != "cpu":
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
    except MissingMandatoryValue as exc:
        raise ConfigError(f"{path}: missing key '{exc.full_key}': params.yaml is the only source of "
                          "settings (no defaults in code); add it") from exc
    except OmegaConfBaseException as exc:
        key = getattr(exc, "full_key", None)
        raise ConfigError(f"{path}: invalid key '{key}': {getattr(exc, 'msg', exc)}") from exc
    assert isinstance(params, Params)
    _check(params, path)
    return params


def sequence_input(p: Params, seq: str) -> SequenceInput:
    """Where sequence ``seq`` comes from: its ``data.inputs`` entry, else ``data.source`` (with
    ``data.kitti_root`` or its ``data.kitti_raw`` entry). Relative paths are joined to
    ``data.real_root``. ConfigError naming the key if the entry is incomplete."""
    d = p.data
    if seq == p.realism.sequence:  # the real drive: from the realism section, paths from the project
        r = p.realism
        return SequenceInput("kitti_raw", drive=r.drive, calib_dir=r.calib_dir, first=r.first,
                             last=r.last, camera_sdf_trunc=r.camera_sdf_trunc)
    if seq in d.inputs:
        s = d.inputs[seq]
        key = f"data.inputs.{seq}"
        step = s.step if d.inputs_step is None else d.inputs_step
        spec = SequenceInput(s.source, s.root, s.seq, s.drive, s.calib_dir, s.first, s.last, step,
                             s.camera_sdf_trunc)
    elif d.source == "kitti":
        key, spec = "data.kitti_root", SequenceInput("kitti", root=d.kitti_root)
    elif d.source == "kitti_raw":
        pool = training_sequences(p)
        if seq not in pool:
            raise ConfigError(f"data.kitti_raw: sequence '{seq}' is not one of the training "
                              f"sequences {pool}")
        r = d.kitti_raw[pool.index(seq)]
        key = f"data.kitti_raw[{pool.index(seq)}]"
        spec = SequenceInput("kitti_raw", drive=r.drive, calib_dir=r.calib_dir, first=r.first,
                             last=r.last, step=r.step)
    else:
        key, spec = "data.source", SequenceInput(d.source)
    if spec.source not in SOURCES:
        raise ConfigError(f"{key}: source must be one of {list(SOURCES)}, got '{spec.source}'")
    need = {"kitti": "root", "kitti_raw": "drive"}.get(spec.source)
    if need and not getattr(spec, need):
        raise ConfigError(f"{key}: source {spec.source} needs '{need}'")
    if spec.first < 0 or (spec.last is not None and spec.last < spec.first) or spec.step < 1:
        raise ConfigError(f"{key}: frame range {spec.first}..{spec.last} step {spec.step} is empty, "
                          "negative or has a step < 1")
    if spec.camera_sdf_trunc is not None and not spec.camera_sdf_trunc > 0:
        raise ConfigError(f"{key}.camera_sdf_trunc must be > 0 (or null), got {spec.camera_sdf_trunc}")
    if d.real_root:
        base = Path(d.real_root).expanduser()
        for attr in ("root", "drive", "calib_dir"):
            v = getattr(spec, attr)
            if v and not Path(v).expanduser().is_absolute():
                setattr(spec, attr, str(base / v))
    return spec


def training_sequences(p: Params) -> list[str]:
    """The sequences models are trained and evaluated on: ``data.sequences`` without the real
    drive of ``realism.sequence`` (built by the same stages, only scored for transfer)."""
    return [s for s in p.data.sequences if s != p.realism.sequence]


def sequence_fusion(p: Params, seq: str) -> FusionConfig:
    """``fusion`` as sequence ``seq`` is fused: with its own camera truncation where its input
    names one (``data.inputs.<seq>.camera_sdf_trunc``; the real drive's ``realism.camera_sdf_trunc``)."""
    t = sequence_input(p, seq).camera_sdf_trunc
    return p.fusion if t is None else dataclasses.replace(p.fusion, camera_sdf_trunc=float(t))


TRAIN_LOSSES = ("berhu", "laplace")
"""Values of ``train.loss``."""
GATE_ON = ("frames", "sequences")
"""Values of ``train.gate_on``."""


def _check(p: Params, path: Path) -> None:
    """Cross-field checks that types alone cannot express."""
    if p.data.source not in ("synthetic", "kitti", "kitti_raw"):
        raise ConfigError(f"{path}: data.source must be 'synthetic', 'kitti' or 'kitti_raw', "
                          f"got '{p.data.source}'")
    if p.render.camera_near not in CAMERA_NEAR:
        raise ConfigError(f"{path}: render.camera_near must be one of {list(CAMERA_NEAR)}, "
                          f"got '{p.render.camera_near}'")
    if p.fusion.carve_views < 0 or p.fusion.carve_ratio < 0:
        raise ConfigError(f"{path}: fusion.carve_views and fusion.carve_ratio must be >= 0, got "
                          f"{p.fusion.carve_views}, {p.fusion.carve_ratio}")
    if p.data.laser_support not in LASER_SUPPORT:
        raise ConfigError(f"{path}: data.laser_support must be one of {list(LASER_SUPPORT)}, "
                          f"got '{p.data.laser_support}'")
    if p.data.source == "kitti" and not p.data.kitti_root:
        raise ConfigError(f"{path}: data.source=kitti needs data.kitti_root")
    r = p.realism
    if r.sequence in p.data.inputs:
        raise ConfigError(f"{path}: data.inputs.{r.sequence}: '{r.sequence}' is realism.sequence, "
                          "whose input is realism.drive; name the entry otherwise")
    if p.data.source == "kitti_raw":
        pool = training_sequences(p)
        if len(p.data.kitti_raw) != len(pool):
            raise ConfigError(f"{path}: data.source=kitti_raw needs one data.kitti_raw entry per "
                              f"training sequence {pool}, got {len(p.data.kitti_raw)}")
        for i, d in enumerate(p.data.kitti_raw):
            if d.first < 0 or (d.last is not None and d.last < d.first):
                raise ConfigError(f"{path}: data.kitti_raw[{i}]: frame range {d.first}..{d.last} "
                                  "is empty or negative")
    if p.data.inputs_step is not None and p.data.inputs_step < 1:
        raise ConfigError(f"{path}: data.inputs_step must be >= 1 (or null), got {p.data.inputs_step}")
    for seq in p.data.sequences:
        if not seq.isalnum():
            raise ConfigError(f"{path}: data.sequences: '{seq}' must be letters and digits (a folder name)")
        try:
            sequence_input(p, seq)
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from exc
    for seq, s in p.data.inputs.items():
        if s.source not in SOURCES:
            raise ConfigError(f"{path}: data.inputs.{seq}.source must be one of {list(SOURCES)}, got '{s.source}'")
    if p.render.backend not in ("pyrender", "raycast"):
        raise ConfigError(f"{path}: render.backend must be 'pyrender' or 'raycast', got '{p.render.backend}'")
    if p.render.platform not in ("egl", "osmesa"):
        raise ConfigError(f"{path}: render.platform must be 'egl' or 'osmesa', got '{p.render.platform}'")
    seeds = [p.train.seed, *p.seed_spread]
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"{path}: seed_spread {p.seed_spread} repeats a seed (train.seed is "
                          f"{p.train.seed}): every seed of the spread must differ")
    if any(s < 0 for s in seeds):
        raise ConfigError(f"{path}: seed_spread and train.seed must be >= 0, got {seeds}")
    for fold in p.folds:
        if fold == r.sequence:
            raise ConfigError(f"{path}: fold '{fold}' is realism.sequence, the real drive scored "
                              "for transfer only: it cannot be a fold")
        if fold not in p.data.sequences:
            raise ConfigError(f"{path}: fold '{fold}' is not one of data.sequences {p.data.sequences}")
    if p.data.A <= 0:
        raise ConfigError(f"{path}: data.A must be > 0")
    if p.remesh.fill_max_px < 0 or p.remesh.depth_stride < 1 or p.remesh.sample_spacing <= 0:
        raise ConfigError(f"{path}: remesh.fill_max_px must be >= 0, depth_stride >= 1, "
                          "sample_spacing > 0")
    if not p.remesh.taus or min(p.remesh.taus) <= 0:
        raise ConfigError(f"{path}: remesh.taus must be a non-empty list of thresholds > 0")
    if r.first < 0 or (r.last is not None and r.last < r.first):
        raise ConfigError(f"{path}: realism: frame range {r.first}..{r.last} is empty or negative")
    if len(r.spread) != 2 or not 0.0 <= r.spread[0] < r.spread[1] <= 1.0:
        raise ConfigError(f"{path}: realism.spread must be two quantiles 0 <= lo < hi <= 1, got {r.spread}")
    if r.edge_ratio <= 1.0 or r.edge_px < 0 or r.camera_sdf_trunc <= 0:
        raise ConfigError(f"{path}: realism.edge_ratio must be > 1, edge_px >= 0, camera_sdf_trunc > 0")
    if len(r.delta_edges) < 2 or any(b <= a for a, b in zip(r.delta_edges, r.delta_edges[1:])):
        raise ConfigError(f"{path}: realism.delta_edges must be at least two increasing bin edges")
    if p.model.relative and p.model.prior == "none":
        raise ConfigError(f"{path}: model.relative needs a model.prior (a filler), got 'none'")
    if not p.train.gate or any(not (k >= 0) for k in p.train.gate):
        raise ConfigError(f"{path}: train.gate must be a non-empty list of k >= 0 (0 = the network "
                          f"everywhere), got {p.train.gate}")
    if p.train.loss not in TRAIN_LOSSES:
        raise ConfigError(f"{path}: train.loss must be one of {list(TRAIN_LOSSES)}, got '{p.train.loss}'")
    if not p.train.members >= 1:
        raise ConfigError(f"{path}: train.members must be >= 1 (networks averaged per model), got {p.train.members}")
    if p.train.gate_on not in GATE_ON:
        raise ConfigError(f"{path}: train.gate_on must be one of {list(GATE_ON)}, got '{p.train.gate_on}'")
    if p.train.loss == "laplace" and not p.model.confidence:
        raise ConfigError(f"{path}: train.loss=laplace needs model.confidence: true (the likelihood's scale)")
    if p.train.outlier_ratio != 0 and not p.train.outlier_ratio > 1:
        raise ConfigError(f"{path}: train.outlier_ratio must be 0 (off) or > 1, got {p.train.outlier_ratio}")
    sp = p.evaluate.sparsification
    if not sp or any(not 0 <= f < 1 for f in sp) or any(b <= a for a, b in zip(sp, sp[1:])):
        raise ConfigError(f"{path}: evaluate.sparsification must be increasing shares in [0, 1), got {sp}")
    if p.evaluate.bootstrap_samples < 100 or not 0 < p.evaluate.bootstrap_level < 1:
        raise ConfigError(f"{path}: evaluate.bootstrap_samples must be >= 100 and bootstrap_level "
                          f"in (0, 1), got {p.evaluate.bootstrap_samples}, {p.evaluate.bootstrap_level}")
    if p.references.guided_radius < 1 or not p.references.guided_eps > 0:
        raise ConfigError(f"{path}: references.guided_radius must be >= 1 and guided_eps > 0")
    oc = p.references.offset_check
    if any(not 0 < a <= 1 for a in oc) or any(b >= a for a, b in zip(oc, oc[1:])):
        raise ConfigError(f"{path}: references.offset_check must be decreasing shares in (0, 1], got {oc}")
    for key, names in (("references.fillers", p.references.fillers),
                       ("references.shift_filler", [p.references.shift_filler])):
        bad = [n for n in names if n not in FILLER_NAMES]
        if bad:
            raise ConfigError(f"{path}: {key}: unknown filler(s) {bad}; known: {sorted(FILLER_NAMES)}")
    methods = (*FILLER_NAMES, *LEARNT_REFERENCE_NAMES)  # what a network can correct, or ship instead
    if p.model.prior not in (*methods, "none"):
        raise ConfigError(f"{path}: model.prior: unknown prior '{p.model.prior}'; known: {[*methods, 'none']}")
    if p.model.abstain != "prior":
        if p.model.abstain not in methods:
            raise ConfigError(f"{path}: model.abstain: unknown method '{p.model.abstain}'; known: "
                              f"{['prior', *methods]}")
        if p.model.prior == "none":
            raise ConfigError(f"{path}: model.abstain needs a model.prior (the method the network corrects)")
        if p.model.abstain in LEARNT_REFERENCE_NAMES and p.model.prior not in LEARNT_REFERENCE_NAMES:
            raise ConfigError(f"{path}: model.abstain '{p.model.abstain}' is a one-number reference: "
                              f"model.prior must be one too (they share its offset), got '{p.model.prior}'")


def to_dict(p: Params) -> dict[str, Any]:
    """Plain-dict view (for store attributes and model checkpoints)."""
    return OmegaConf.to_container(OmegaConf.structured(p), resolve=True)  # type: ignore[return-value]
