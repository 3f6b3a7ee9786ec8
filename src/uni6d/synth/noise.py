"""Sensor noise for the sensor-like "real" domain of the synthetic benchmark (SPEC §6).

Turns an exact rendered depth map and image into what a structured-light / ToF RGB-D camera
would deliver. Every effect has its own knob in :class:`SensorNoiseConfig` /
:class:`PhotometricNoiseConfig`, and a probability, sigma or count of 0 switches it off
(:meth:`SensorNoiseConfig.off` switches off all of them).

Depth model (:func:`apply_depth_noise`), in the order applied; z is the clean depth (m),
theta the incidence angle between the viewing ray and the surface normal:

1. Incidence angle. From ``normals`` when given, else from the depth itself: the cross product
   of one-sided differences of the back-projected points (along each image axis, towards the
   neighbour with the smaller depth step, so a tangent never straddles a discontinuity as a
   central difference would), exact on planes. Where both neighbours are across a discontinuity theta is
   unknown and taken as 0. theta is clipped to ``max_incidence_rad`` before it enters the
   Nguyen terms below, whose fit diverges as theta -> 90 deg.
2. Lateral noise at depth edges (Nguyen et al. 2012: sigma_L = 0.8 + 0.035 theta / (pi/2 -
   theta) px, the angle term only with ``use_incidence_angle``). Within ``lateral_band_px`` of
   a discontinuity each valid pixel takes the depth of the pixel nearest to its position
   displaced by N(0, sigma_L^2) px in u and v: a nearest-pixel resample, so depths never blend
   across the edge (a pixel may take a missing neighbour's 0 and go missing). Elsewhere lateral noise is invisible on a depth map of
   a smooth surface, so it is not simulated there.
3. Axial noise (Nguyen et al. 2012, fitted on a Kinect v1)::

       sigma_z(z, theta) = a + b (z - z0)^2                                     theta <= 60 deg
                         = a + b (z - z0)^2 + c / sqrt(z) * theta^2 / (pi/2 - theta)^2   above

   with a = 0.0012 m, b = 0.0019 m^-1, z0 = 0.4 m, c = 0.0001 m^1.5 (the second line only
   with ``use_incidence_angle``); the depth gets z + sigma_z N(0, 1), independently per pixel,
   with z and theta of the pixel the lateral step resampled from.
   3b. Flying pixels (off by default): a pixel at a discontinuity becomes, with
   ``flying_pixel_prob``, a mixed pixel between the two surfaces: its depth moves a uniform
   fraction of the way to its 4-neighbour with the largest step (the surface across the edge),
   as the mixed returns of ToF and the interpolated edges of structured light do.
4. Dropouts at depth discontinuities: within ``edge_dropout_band_px`` of one (both sides, and
   next to missing pixels), each pixel goes missing with ``edge_dropout_prob`` (the projector
   shadow and the mixed pixels of structured light and ToF). Two 4-neighbours are across a
   discontinuity when their step exceeds ``z_near * tan(edge_angle_rad) / f`` (f = fx along
   rows, fy along columns): a step that a surface could only make if it were inclined more
   than ``edge_angle_rad`` to the ray, so the test does not depend on the image resolution.
5. Dropouts at grazing incidence: theta > ``grazing_angle_rad`` goes missing with
   ``grazing_dropout_prob`` (too little of the projected light returns).
   5b. Projector shadow (off by default; :func:`projector_shadow`): with a projector
   ``projector_offset_m`` from the camera along +x, the surfaces that a nearer one hides from
   the projector go missing, a band of f b (1/z_near - 1/z_far) px on the side of each object
   away from the projector (the one-sided IR shadow of structured-light cameras). Geometry
   only, no random draw.
6. Random holes: a uniform count in ``hole_count`` of filled ellipses, semi-axes uniform in
   ``hole_radius_px``, uniform centre and angle (specular or absorbing patches).
7. Speckle: each pixel goes missing with about ``speckle_prob``.
   7b. Dark surfaces (off by default): a pixel whose clean luminance Y is under
   ``dark_threshold_dn`` goes missing with ``dark_dropout_prob`` (1 - Y / threshold); it needs
   the clean image (``rgb``).
   8a. Systematic depth error (off by default): z' = z + ``depth_bias_m`` +
   ``depth_scale_error`` z + ``depth_bias_quadratic_per_m`` z^2 on every measured pixel, the
   same in every frame (a calibration bias; structured-light error grows with z^2).
   8b. Multipath (off by default): light that bounces twice inside a concave part (an inner
   corner, the inside of a mug, where an object meets the table) arrives late, so a ToF camera
   measures such surfaces too far. A pixel whose clean depth lies behind the mean of its
   opposite neighbour pairs within ``multipath_radius_px`` (pairs not across a
   discontinuity, by the test of step 4 scaled to their distance; :func:`concavity`) is pushed
   back by ``multipath_gain`` times that difference: 0 on planes and convex surfaces, largest
   in creases. No draw.
8. Quantisation: ``"mm"`` rounds to ``quantisation_step_m`` (1 mm, the uint16-mm file format
   of most RGB-D datasets); ``"disparity"`` rounds the disparity d = f B / z to
   ``disparity_step_px`` (Kinect-v1-like B = 7.5 cm and 1/8 px; Khoshelham & Elberink 2012
   derive this depth resolution), whose depth step grows as z^2 step / (f B) with f = fx:
   about 2.9 mm at 1 m for f = 580 px; ``"none"`` keeps float32 depth.
9. Range limit: measured depths outside [``min_depth_m``, ``max_depth_m``] become 0.

Pixels that are 0 (or NaN / inf) in the input are 0 in the output. The random effects are
i.i.d. per frame; there is no temporal correlation. An effect that is off draws nothing from the
generator, so switching on a later one leaves the earlier effects' draws as they were.

Photometric model (:func:`apply_photometric_noise`, 8-bit levels "DN"): an optional exposure
error (the image scaled by 2^e, e uniform in +-``exposure_ev`` stops) and vignetting (scaled by
1 - ``vignetting`` (r / r_corner)^2), optional optical blur (Gaussian defocus, linear motion at a
random angle), then Gaussian noise of variance ``read_noise_sigma^2 + shot_noise_gain * I`` (read
noise plus the Gaussian approximation of Poisson shot noise, I the signal in DN), then a
per-channel colour-balance gain N(1, ``channel_gain_sigma^2``) and an optional white-balance
tilt (red 1 + t, blue 1 - t, t uniform in +-``white_balance_shift``), rounding and clipping,
then optional JPEG compression.

Sources: C. V. Nguyen, S. Izadi, D. Lovell, "Modeling Kinect Sensor Noise for Improved 3D
Reconstruction and Tracking", 3DIMPVT 2012; K. Khoshelham, S. O. Elberink, "Accuracy and
Resolution of Kinect Depth Data for Indoor Mapping Applications", Sensors 2012; A. Handa et
al., "A Benchmark for RGB-D Visual Odometry, 3D Reconstruction and SLAM" (ICL-NUIM), ICRA 2014,
for the idea of simulating a sensor on exact renders.

Conventions: OpenCV camera frame, metres, pixel centres at integer (u, v), depth 0 = missing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from uni6d.geometry.checks import check_depth_m, check_intrinsics, check_rng, is_int, is_real

__all__ = [
    "SensorNoiseConfig",
    "PhotometricNoiseConfig",
    "DepthNoiseStats",
    "apply_depth_noise",
    "apply_photometric_noise",
    "axial_noise_sigma",
    "incidence_angles",
    "depth_noise_stats",
    "projector_shadow",
    "concavity",
]

_QUANTISATIONS = ("mm", "disparity", "none")


# --------------------------------------------------------------------------------------
# configs
# --------------------------------------------------------------------------------------
def _field_error(owner: str, name: str, expected: str, value) -> ValueError:
    return ValueError(f"{owner}.{name} must be {expected}, got {value!r}")


@dataclass(frozen=True)
class SensorNoiseConfig:
    """Depth noise of a structured-light / ToF camera (module docstring for the model).

    Attributes:
        axial_a_m: a of sigma_z, metres (Nguyen: 0.0012).
        axial_b_per_m: b of sigma_z, 1/m (Nguyen: 0.0019).
        axial_z0_m: z0 of sigma_z, metres (Nguyen: 0.4).
        use_incidence_angle: add Nguyen's incidence-angle terms to sigma_z and sigma_L.
        axial_angle_coeff: c of the angle term of sigma_z, m^1.5 (Nguyen: 0.0001).
        axial_angle_from_rad: the angle term applies above this incidence (Nguyen: 60 deg).
        max_incidence_rad: theta is clipped here before the angle terms, in (0, pi/2).
        lateral_sigma_px: sigma_L at normal incidence, pixels (Nguyen: 0.8); 0 = off.
        lateral_angle_coeff_px: 0.035 of Nguyen's sigma_L angle term, pixels.
        lateral_band_px: pixels on each side of a discontinuity that get lateral noise; 0 = off.
        edge_angle_rad: a neighbour step steeper than a surface at this incidence is a
            discontinuity (step > z tan(edge_angle) / f), in (0, pi/2).
        edge_dropout_prob: probability that a pixel in the edge band goes missing, [0, 1].
        edge_dropout_band_px: pixels on each side of a discontinuity that may drop out; 0 = off.
        grazing_angle_rad: incidence above which pixels may drop out, in (0, pi/2).
        grazing_dropout_prob: their probability of going missing, [0, 1].
        hole_count: (lo, hi) ints, number of hole ellipses, uniform in [lo, hi].
        hole_radius_px: (lo, hi) semi-axes of a hole, pixels, uniform, 0 < lo <= hi.
        speckle_prob: probability of a pixel going missing anywhere, [0, 1].
        quantisation: ``"mm"``, ``"disparity"`` or ``"none"``.
        quantisation_step_m: the ``"mm"`` step, metres (1 mm).
        disparity_baseline_m: B of the ``"disparity"`` mode, metres (Kinect v1: 0.075).
        disparity_step_px: disparity resolution, pixels (Kinect v1: 1/8).
        min_depth_m: shorter measured depths become 0, >= 0.
        max_depth_m: longer measured depths become 0, > min_depth_m (may be inf).
        flying_pixel_prob: probability that a pixel at a depth discontinuity becomes a mixed
            ("flying") pixel, its depth uniform between its own and its neighbour's across the
            discontinuity, [0, 1]; 0 = off.
        projector_offset_m: the projector's offset from the camera along the camera's +x axis,
            metres (structured light; the sign says on which side). Surfaces that the projector
            cannot see past a nearer one, its shadow, go missing; 0 = off.
        depth_bias_m, depth_scale_error, depth_bias_quadratic_per_m: a systematic depth error,
            the same in every frame (a calibration bias): z' = z + bias + scale z + quadratic
            z^2 (metres; scale is relative, > -1); all 0 = off.
        dark_dropout_prob: dark surfaces return too little light: a pixel whose clean 8-bit
            luminance Y is under ``dark_threshold_dn`` goes missing with probability
            ``dark_dropout_prob`` (1 - Y / threshold), [0, 1]; 0 = off. Needs the clean image
            (``rgb`` of :func:`apply_depth_noise`).
        dark_threshold_dn: that luminance, in (0, 255].
        multipath_gain: the multipath bias per metre of concavity (step 8b), >= 0; 0 = off.
        multipath_radius_px: the neighbourhood of the concavity, pixels, in [1, 32].
    """

    axial_a_m: float = 0.0012
    axial_b_per_m: float = 0.0019
    axial_z0_m: float = 0.4
    use_incidence_angle: bool = True
    axial_angle_coeff: float = 0.0001
    axial_angle_from_rad: float = math.pi / 3
    max_incidence_rad: float = math.radians(80.0)
    lateral_sigma_px: float = 0.8
    lateral_angle_coeff_px: float = 0.035
    lateral_band_px: int = 2
    edge_angle_rad: float = math.radians(85.0)
    edge_dropout_prob: float = 0.5
    edge_dropout_band_px: int = 2
    grazing_angle_rad: float = math.radians(75.0)
    grazing_dropout_prob: float = 0.8
    hole_count: tuple[int, int] = (0, 3)
    hole_radius_px: tuple[float, float] = (2.0, 12.0)
    speckle_prob: float = 0.002
    quantisation: str = "mm"
    quantisation_step_m: float = 0.001
    disparity_baseline_m: float = 0.075
    disparity_step_px: float = 0.125
    min_depth_m: float = 0.2
    max_depth_m: float = 4.0
    flying_pixel_prob: float = 0.0
    projector_offset_m: float = 0.0
    depth_bias_m: float = 0.0
    depth_scale_error: float = 0.0
    depth_bias_quadratic_per_m: float = 0.0
    dark_dropout_prob: float = 0.0
    dark_threshold_dn: float = 40.0
    multipath_gain: float = 0.0
    multipath_radius_px: int = 4

    def __post_init__(self) -> None:
        own = "SensorNoiseConfig"
        for name in ("axial_a_m", "axial_b_per_m", "axial_angle_coeff", "lateral_sigma_px", "lateral_angle_coeff_px"):
            value = getattr(self, name)
            if not (is_real(value) and math.isfinite(value) and value >= 0):
                raise _field_error(own, name, "a finite number >= 0", value)
        if not (is_real(self.axial_z0_m) and math.isfinite(self.axial_z0_m)):
            raise _field_error(own, "axial_z0_m", "a finite number (metres)", self.axial_z0_m)
        if not isinstance(self.use_incidence_angle, (bool, np.bool_)):
            raise _field_error(own, "use_incidence_angle", "a bool", self.use_incidence_angle)
        for name in ("axial_angle_from_rad", "max_incidence_rad", "edge_angle_rad", "grazing_angle_rad"):
            value = getattr(self, name)
            if not (is_real(value) and 0 < value < math.pi / 2):
                raise _field_error(own, name, "an angle in radians in (0, pi/2)", value)
        for name in (
            "edge_dropout_prob",
            "grazing_dropout_prob",
            "speckle_prob",
            "flying_pixel_prob",
            "dark_dropout_prob",
        ):
            value = getattr(self, name)
            if not (is_real(value) and 0 <= value <= 1):
                raise _field_error(own, name, "a probability in [0, 1]", value)
        for name in ("lateral_band_px", "edge_dropout_band_px"):
            value = getattr(self, name)
            if not (is_int(value) and 0 <= value <= 64):
                raise _field_error(own, name, "an int in [0, 64] (pixels)", value)
        count = _pair(self.hole_count)
        if count is None or not all(is_int(c) for c in count) or not 0 <= count[0] <= count[1]:
            raise _field_error(own, "hole_count", "two ints (lo, hi) with 0 <= lo <= hi", self.hole_count)
        radius = _pair(self.hole_radius_px)
        if radius is None or not all(is_real(r) and math.isfinite(r) for r in radius) or not 0 < radius[0] <= radius[1]:
            raise _field_error(
                own, "hole_radius_px", "two numbers (lo, hi) with 0 < lo <= hi (pixels)", self.hole_radius_px
            )
        # YAML gives lists: store tuples so the frozen config stays hashable.
        object.__setattr__(self, "hole_count", (int(count[0]), int(count[1])))
        object.__setattr__(self, "hole_radius_px", (float(radius[0]), float(radius[1])))
        if self.quantisation not in _QUANTISATIONS:
            raise _field_error(own, "quantisation", f"one of {_QUANTISATIONS}", self.quantisation)
        for name in ("quantisation_step_m", "disparity_baseline_m", "disparity_step_px"):
            value = getattr(self, name)
            if not (is_real(value) and math.isfinite(value) and value > 0):
                raise _field_error(own, name, "a finite number > 0", value)
        for name in ("projector_offset_m", "depth_bias_m", "depth_scale_error", "depth_bias_quadratic_per_m"):
            value = getattr(self, name)
            if not (is_real(value) and math.isfinite(value)):
                raise _field_error(own, name, "a finite number", value)
        if not (is_real(self.multipath_gain) and math.isfinite(self.multipath_gain) and self.multipath_gain >= 0):
            raise _field_error(own, "multipath_gain", "a finite number >= 0", self.multipath_gain)
        if not (is_int(self.multipath_radius_px) and 1 <= self.multipath_radius_px <= 32):
            raise _field_error(own, "multipath_radius_px", "an int in [1, 32] (pixels)", self.multipath_radius_px)
        if not (is_real(self.dark_threshold_dn) and 0 < self.dark_threshold_dn <= 255):
            raise _field_error(
                own, "dark_threshold_dn", "a number in (0, 255] (8-bit luminance)", self.dark_threshold_dn
            )
        if not self.depth_scale_error > -1:
            raise _field_error(own, "depth_scale_error", "a number > -1 (a relative error)", self.depth_scale_error)
        if not (is_real(self.min_depth_m) and math.isfinite(self.min_depth_m) and self.min_depth_m >= 0):
            raise _field_error(own, "min_depth_m", "a finite number >= 0 (metres)", self.min_depth_m)
        if not (is_real(self.max_depth_m) and self.max_depth_m > self.min_depth_m):
            raise _field_error(
                own, "max_depth_m", f"a number > min_depth_m = {self.min_depth_m!r} (metres)", self.max_depth_m
            )

    @classmethod
    def off(cls, **overrides) -> "SensorNoiseConfig":
        """A config with every effect switched off (the identity on depth), then ``overrides``.

        Example: ``SensorNoiseConfig.off(quantisation="mm")`` only quantises. The angle
        coefficients keep their defaults, so ``use_incidence_angle=True`` brings back the axial
        angle term even with ``axial_a_m = axial_b_per_m = 0``.
        """
        base = dict(
            axial_a_m=0.0,
            axial_b_per_m=0.0,
            use_incidence_angle=False,
            lateral_sigma_px=0.0,
            lateral_band_px=0,
            edge_dropout_prob=0.0,
            edge_dropout_band_px=0,
            grazing_dropout_prob=0.0,
            hole_count=(0, 0),
            speckle_prob=0.0,
            quantisation="none",
            min_depth_m=0.0,
            max_depth_m=math.inf,
        )
        base.update(overrides)
        return cls(**base)


def _pair(value) -> tuple | None:
    try:
        lo, hi = value
    except (TypeError, ValueError):
        return None
    return lo, hi


@dataclass(frozen=True)
class PhotometricNoiseConfig:
    """Image noise of a colour camera, in 8-bit levels (DN); module docstring for the model.

    Attributes:
        read_noise_sigma: signal-independent Gaussian noise, DN, >= 0.
        shot_noise_gain: shot-noise variance per DN of signal (var = gain * I), >= 0; about
            255 / full-well electrons (0.05: sigma 3.2 DN at I = 200).
        channel_gain_sigma: std of the per-channel colour-balance gain around 1, >= 0.
        defocus_sigma_px: Gaussian blur sigma, pixels; 0 = off.
        motion_blur_px: length of a linear motion-blur kernel at a random angle, pixels;
            0 or 1 = off.
        jpeg_quality: JPEG quality 1-100 of a compress/decompress round trip; None = off.
        exposure_ev: the exposure is off by e stops, e uniform in [-exposure_ev, exposure_ev]
            (the image scaled by 2^e before the sensor noise); 0 = off.
        white_balance_shift: a colour-temperature tilt t uniform in [-shift, shift]: red scaled
            by 1 + t, blue by 1 - t, after the colour-balance gain, in [0, 1); 0 = off.
        vignetting: the fall-off of brightness at the image corners, a fraction: the image is
            scaled by 1 - vignetting (r / r_corner)^2 (r from the image centre), before the
            sensor noise, in [0, 1); 0 = off.
    """

    read_noise_sigma: float = 2.0
    shot_noise_gain: float = 0.05
    channel_gain_sigma: float = 0.03
    defocus_sigma_px: float = 0.0
    motion_blur_px: int = 0
    jpeg_quality: int | None = None
    exposure_ev: float = 0.0
    white_balance_shift: float = 0.0
    vignetting: float = 0.0

    def __post_init__(self) -> None:
        own = "PhotometricNoiseConfig"
        for name in ("read_noise_sigma", "shot_noise_gain", "channel_gain_sigma", "defocus_sigma_px"):
            value = getattr(self, name)
            if not (is_real(value) and math.isfinite(value) and value >= 0):
                raise _field_error(own, name, "a finite number >= 0", value)
        if not (is_int(self.motion_blur_px) and 0 <= self.motion_blur_px <= 255):
            raise _field_error(own, "motion_blur_px", "an int in [0, 255] (pixels)", self.motion_blur_px)
        if self.jpeg_quality is not None and not (is_int(self.jpeg_quality) and 1 <= self.jpeg_quality <= 100):
            raise _field_error(own, "jpeg_quality", "None or an int in [1, 100]", self.jpeg_quality)
        if not (is_real(self.exposure_ev) and math.isfinite(self.exposure_ev) and self.exposure_ev >= 0):
            raise _field_error(own, "exposure_ev", "a finite number >= 0 (stops)", self.exposure_ev)
        for name in ("white_balance_shift", "vignetting"):
            value = getattr(self, name)
            if not (is_real(value) and 0 <= value < 1):
                raise _field_error(own, name, "a number in [0, 1)", value)

    @classmethod
    def off(cls, **overrides) -> "PhotometricNoiseConfig":
        """A config with every effect switched off (the identity on images), then ``overrides``."""
        base = dict(read_noise_sigma=0.0, shot_noise_gain=0.0, channel_gain_sigma=0.0)
        base.update(overrides)
        return cls(**base)


# --------------------------------------------------------------------------------------
# checks
# --------------------------------------------------------------------------------------


def _check_config(config, cls) -> None:
    if not isinstance(config, cls):
        raise TypeError(f"config must be a {cls.__name__}, got {type(config).__name__}")


def _check_normals(normals, shape: tuple[int, int]) -> np.ndarray:
    if not isinstance(normals, np.ndarray):
        raise TypeError(f"normals must be a numpy array (H, W, 3) camera frame, got {type(normals).__name__}")
    if normals.shape != shape + (3,):
        raise ValueError(f"normals must have shape {shape + (3,)} (that of depth_m plus 3), got {normals.shape}")
    if not np.issubdtype(normals.dtype, np.floating):
        raise TypeError(f"normals must be float (H, W, 3), got {normals.dtype}")
    return normals.astype(np.float32, copy=False)


# --------------------------------------------------------------------------------------
# geometry: discontinuities and incidence angles
# --------------------------------------------------------------------------------------
def _views(a: np.ndarray, axis: int, lo: slice, hi: slice) -> tuple[np.ndarray, np.ndarray]:
    """Two slices of ``a`` along ``axis`` (views, no copies)."""
    first, second = [slice(None)] * a.ndim, [slice(None)] * a.ndim
    first[axis], second[axis] = lo, hi
    return a[tuple(first)], a[tuple(second)]


def _steps(z: np.ndarray, axis: int, f: float, tan_edge: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Neighbour steps along ``axis`` and which of them are discontinuities.

    Returns ``(step, abs_step, jump)``, each (H, W-1) for axis 1 or (H-1, W) for axis 0:
    float32 ``z[i+1] - z[i]``, its absolute value, and bool, True where the step is steeper than
    a surface at ``edge_angle`` (``|step| > z_near tan(edge_angle) / f``) or exactly one of
    the two pixels is missing.
    """
    lo, hi = _views(z, axis, slice(None, -1), slice(1, None))
    step = hi - lo
    abs_step = np.abs(step)
    # a missing pixel (0) makes the threshold 0, so a valid-missing pair is always a jump
    jump = abs_step > np.minimum(lo, hi) * np.float32(tan_edge / f)
    return step, abs_step, jump


def _discontinuity_pixels(jump_u: np.ndarray, jump_v: np.ndarray) -> np.ndarray:
    """(H, W) bool: both pixels of every neighbour pair across a discontinuity."""
    h, w = jump_u.shape[0], jump_v.shape[1]
    edge = np.zeros((h, w), bool)
    edge[:, 1:] |= jump_u
    edge[:, :-1] |= jump_u
    edge[1:, :] |= jump_v
    edge[:-1, :] |= jump_v
    return edge


def _band(edge: np.ndarray, band_px: int) -> np.ndarray:
    """Pixels within ``band_px`` of a discontinuity on either side (1: its two pixels only)."""
    if band_px <= 1:
        return edge.copy()
    size = 2 * band_px - 1
    return cv2.dilate(edge.view(np.uint8), np.ones((size, size), np.uint8)).view(bool)


def _one_sided(
    z: np.ndarray, step: np.ndarray, abs_step: np.ndarray, jump: np.ndarray, axis: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per pixel, the difference towards the neighbour with the smaller step, not across a jump.

    Returns ``(dz, z_nb, ok)``, each (H, W): ``dz`` the step towards that neighbour as a forward
    difference (``z[i+1] - z[i]`` or ``z[i] - z[i-1]``), ``z_nb`` the neighbour's depth, and
    ``ok``, False where both neighbours are across a discontinuity or off the image.
    """
    shape = list(z.shape)
    shape[axis] += 1
    inner = [slice(None)] * 2
    inner[axis] = slice(1, -1)
    inner = tuple(inner)
    cost = np.full(shape, np.inf, np.float32)
    cost[inner] = abs_step
    np.copyto(cost[inner], np.inf, where=jump)
    padded_step = np.zeros(shape, np.float32)
    padded_step[inner] = step
    cost_back, cost_fwd = _views(cost, axis, slice(None, -1), slice(1, None))
    use_back = cost_back < cost_fwd
    ok = np.minimum(cost_back, cost_fwd) < np.inf
    # a copy then a masked copy is about twice as fast as np.where here
    step_back, step_fwd = _views(padded_step, axis, slice(None, -1), slice(1, None))
    dz = step_fwd.copy()
    np.copyto(dz, step_back, where=use_back)
    # the neighbour's depth: z + dz forward, z - dz backward
    z_nb = z + dz
    np.subtract(z, dz, out=z_nb, where=use_back)
    return dz, z_nb, ok


def _cos2_incidence_from_depth(
    z: np.ndarray, K: np.ndarray, tan_edge: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """cos^2 of the incidence angle from the depth alone, and the row/column jump masks.

    With r = K^-1 (u, v, 1) (so P = Z r), a = K^-1[:, 0], b = K^-1[:, 1], c = K^-1[:, 2], the
    one-sided differences of the points are D_u = dZ_u r + Z_u' a and D_v = dZ_v r + Z_v' b
    (Z' the neighbour's depth; exact for a plane). Their cross product is
    n = dZ_u Z_v' (r x b) + Z_u' dZ_v (a x r) + Z_u' Z_v' (a x b) with r x b = u (a x b) + c x b
    and a x r = v (a x b) + a x c, and n . r = Z_u' Z_v' det(K^-1), so no (H, W, 3) array of
    points is needed and the per-pixel vectors are rows (of u) and columns (of v).
    """
    h, w = z.shape
    Kinv = np.linalg.inv(K)
    a, b, c = Kinv[:, 0], Kinv[:, 1], Kinv[:, 2]
    # scaled by |det K| (= fx fy without skew) so the float32 terms are O(1) and, without
    # skew, the coefficients are -fx, -fy, u - cx, v - cy and 1
    scale = abs(np.linalg.det(K))
    m, q, s = np.cross(a, b) * scale, np.cross(c, b) * scale, np.cross(a, c) * scale
    step_u, abs_u, jump_u = _steps(z, 1, K[0, 0], tan_edge)
    step_v, abs_v, jump_v = _steps(z, 0, K[1, 1], tan_edge)
    dz_u, z_u, ok_u = _one_sided(z, step_u, abs_u, jump_u, 1)
    dz_v, z_v, ok_v = _one_sided(z, step_v, abs_v, jump_v, 0)
    u = np.arange(w, dtype=np.float64)[None, :]
    v = np.arange(h, dtype=np.float64)[:, None]
    A, B, C = dz_u * z_v, z_u * dz_v, z_u * z_v
    n2 = None
    r2 = None
    for k in range(3):
        terms = []
        if m[k] != 0 or q[k] != 0:
            terms.append(A * (u * m[k] + q[k]).astype(np.float32))
        if m[k] != 0 or s[k] != 0:
            terms.append(B * (v * m[k] + s[k]).astype(np.float32))
        if m[k] != 0:
            terms.append(C * np.float32(m[k]))
        if terms:
            nk = terms[0] if len(terms) == 1 else sum(terms[1:], terms[0])
            n2 = nk * nk if n2 is None else n2 + nk * nk
        # a ray component is a row (of u) plus a column (of v); without skew one of them is 0,
        # so only the final sum is a full image
        row, col = (u * a[k] + c[k]).astype(np.float32), (v * b[k]).astype(np.float32)
        if a[k] == 0 and b[k] == 0:
            rk = np.float32(c[k])
        elif b[k] == 0:
            rk = row
        elif a[k] == 0:
            rk = col + np.float32(c[k])
        else:
            rk = row + col
        r2 = rk * rk if r2 is None else r2 + rk * rk
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        cos2 = np.minimum(C * C / (n2 * r2), np.float32(1))
    # unknown (both neighbours across a discontinuity, a missing pixel): normal incidence;
    # C > 0 also guarantees |n| > 0 (n . r = C det(K^-1) != 0)
    np.copyto(cos2, np.float32(1), where=~(ok_u & ok_v & (C > 0)))
    return cos2, jump_u, jump_v


def _cos2_incidence_from_normals(normals: np.ndarray, K: np.ndarray) -> np.ndarray:
    h, w = normals.shape[:2]
    Kinv = np.linalg.inv(K)
    u = np.arange(w, dtype=np.float64)[None, :]
    v = np.arange(h, dtype=np.float64)[:, None]
    dot = np.zeros((h, w), np.float32)
    r2 = np.zeros((h, w), np.float32)
    for k in range(3):
        rk = (u * Kinv[k, 0] + v * Kinv[k, 1] + Kinv[k, 2]).astype(np.float32)
        dot += normals[..., k] * rk
        r2 += rk * rk
    n2 = np.einsum("hwk,hwk->hw", normals, normals)
    with np.errstate(divide="ignore", invalid="ignore"):
        cos2 = dot * dot / (n2 * r2)
    # a zero (unknown) normal counts as normal incidence
    return np.where(n2 > 0, np.minimum(cos2, 1.0), 1.0).astype(np.float32)


def incidence_angles(depth_m: np.ndarray, K: np.ndarray, normals: np.ndarray | None = None) -> np.ndarray:
    """Angle between each pixel's viewing ray and its surface normal (0 = facing the camera).

    Computed as step 1 of the depth model (module docstring) with the default
    ``edge_angle_rad``; exposed for diagnostics and tests.

    Args:
        depth_m: (H, W) float32 metres, 0 = missing.
        K: (3, 3) intrinsics, pixels.
        normals: optional (H, W, 3) camera-frame normals (any length, either orientation);
            a zero normal means unknown.

    Returns:
        (H, W) float32 radians in [0, pi/2]; 0 where missing or unknown.
    """
    depth_m = check_depth_m(depth_m)
    K = check_intrinsics(K)
    z = np.where(np.isfinite(depth_m), depth_m, 0).astype(np.float32)
    if normals is None:
        cos2 = _cos2_incidence_from_depth(z, K, math.tan(SensorNoiseConfig.edge_angle_rad))[0]
    else:
        cos2 = _cos2_incidence_from_normals(_check_normals(normals, z.shape), K)
    theta = np.arccos(np.sqrt(cos2))
    return np.where(z > 0, theta, 0).astype(np.float32)


# --------------------------------------------------------------------------------------
# depth
# --------------------------------------------------------------------------------------
def axial_noise_sigma(depth_m, incidence_rad=None, config: SensorNoiseConfig = SensorNoiseConfig()) -> np.ndarray:
    """The configured axial noise sigma_z(z, theta) (Nguyen et al. 2012; module docstring).

    Args:
        depth_m: (*) clean depth, metres (> 0 where it matters).
        incidence_rad: (*) incidence angle theta, radians, or None for theta = 0; used only when
            ``config.use_incidence_angle``; clipped to ``config.max_incidence_rad``.
        config: the noise model.

    Returns:
        (*) float64 sigma_z, metres (``a + b (z - z0)^2 [+ angle term]``).
    """
    _check_config(config, SensorNoiseConfig)
    z = np.asarray(depth_m, dtype=np.float64)
    sigma = config.axial_a_m + config.axial_b_per_m * (z - config.axial_z0_m) ** 2
    if config.use_incidence_angle and incidence_rad is not None and config.axial_angle_coeff > 0:
        theta = np.minimum(np.asarray(incidence_rad, dtype=np.float64), config.max_incidence_rad)
        with np.errstate(divide="ignore", invalid="ignore"):
            term = config.axial_angle_coeff / np.sqrt(z) * theta**2 / (math.pi / 2 - theta) ** 2
        sigma = sigma + np.where((theta > config.axial_angle_from_rad) & (z > 0), term, 0.0)
    return sigma


def _across(z: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(H, W) the depth of each pixel's valid 4-neighbour with the largest depth step (its own
    depth where it has none): the surface across a discontinuity, for a flying pixel's mix."""
    best = z.copy()
    best_step = np.zeros_like(z)
    for axis in (0, 1):
        for shift in (1, -1):
            nb = np.roll(z, shift, axis=axis)
            ok = np.roll(valid, shift, axis=axis)
            edge = [slice(None)] * 2
            edge[axis] = slice(0, 1) if shift == 1 else slice(-1, None)
            ok[tuple(edge)] = False  # no wrap-around
            step = np.where(ok, np.abs(nb - z), 0)
            take = step > best_step
            best = np.where(take, nb, best)
            best_step = np.where(take, step, best_step)
    return best


def concavity(
    depth_m: np.ndarray, K: np.ndarray, radius_px: int, edge_angle_rad: float = math.radians(85.0)
) -> np.ndarray:
    """(H, W) float32 metres: how far each pixel's depth lies behind the mean of its opposite
    neighbour pairs in the (2 r + 1)^2 window (0 where it lies in front, or is missing).

    A pair (the pixels at +d and -d) counts when both are connected to the centre: a depth that
    differs by less than ``z |d| tan(edge_angle) / f`` (f the mean focal length), the
    discontinuity test of :func:`apply_depth_noise` scaled to their distance, so a surface
    across an occluding edge does not count. Pairs keep the mean symmetric, so the result is
    exactly 0 where the depth is linear in the pixel coordinates, also at the image border
    and next to missing pixels, and positive in a crease.
    """
    z = np.asarray(depth_m, np.float64)
    valid = np.isfinite(z) & (z > 0)
    z = np.where(valid, z, 0.0)
    h, w = z.shape
    r = int(radius_px)
    slope = math.tan(edge_angle_rad) / (0.5 * (float(K[0, 0]) + float(K[1, 1])))
    pad = np.pad(z, r)
    total = np.zeros_like(z)
    count = np.zeros_like(z)
    for dy in range(0, r + 1):
        for dx in range(-r, r + 1):
            if dy == 0 and dx <= 0:  # each pair once
                continue
            limit = z * math.hypot(dx, dy) * slope
            a = pad[r + dy : r + dy + h, r + dx : r + dx + w]
            b = pad[r - dy : r - dy + h, r - dx : r - dx + w]
            ok = (a > 0) & (b > 0) & (np.abs(a - z) < limit) & (np.abs(b - z) < limit)
            total += np.where(ok, 0.5 * (a + b), 0.0)
            count += ok
    behind = np.where(valid & (count > 0), z - total / np.maximum(count, 1), 0.0)
    return np.maximum(behind, 0.0).astype(np.float32)


def projector_shadow(depth_m: np.ndarray, K: np.ndarray, offset_m: float) -> np.ndarray:
    """(H, W) bool: the pixels a structured-light projector cannot light, for a projector
    ``offset_m`` along the camera's +x axis (rectified, the camera's intrinsics).

    A point at pixel u with depth z lies on projector column u_p = u - f b / z. Along a row,
    the projector lights the nearest surface on each of its columns, so a point is in shadow
    when a pixel beyond it (to its right for b > 0, to its left for b < 0) maps to a projector
    column at least half a pixel behind its own: a nearer surface is on the projector's ray.
    The shadow falls on the side away from the projector, f b (1/z_near - 1/z_far) px wide.
    Missing pixels (0) neither cast nor receive a shadow.
    """
    z = np.asarray(depth_m, np.float64)
    if offset_m < 0:  # the mirror image: a projector on the left is one on the right of the flipped rows
        return projector_shadow(z[:, ::-1], K, -offset_m)[:, ::-1]
    valid = np.isfinite(z) & (z > 0)
    h, w = z.shape
    u = np.arange(w, dtype=np.float64)[None, :]
    with np.errstate(divide="ignore"):
        u_p = np.where(valid, u - float(K[0, 0]) * offset_m / np.where(valid, z, np.inf), np.inf)
    # occluders lie to the right: the least projector column of the pixels right of u
    right = np.minimum.accumulate(u_p[:, ::-1], axis=1)[:, ::-1]
    beyond = np.concatenate([right[:, 1:], np.full((h, 1), np.inf)], axis=1)
    return valid & (beyond < u_p - 0.5)


def apply_depth_noise(
    depth_m: np.ndarray,
    K: np.ndarray,
    rng: np.random.Generator,
    config: SensorNoiseConfig = SensorNoiseConfig(),
    normals: np.ndarray | None = None,
    rgb: np.ndarray | None = None,
) -> np.ndarray:
    """Make an exact depth map look like a structured-light / ToF sensor's (module docstring).

    Pure: the inputs are not modified; the same ``rng`` state gives the same output.

    Args:
        depth_m: (H, W) float32 clean depth, metres, 0 = missing (NaN / inf count as missing).
        K: (3, 3) intrinsics, pixels.
        rng: the random generator (``np.random.default_rng(seed)``).
        config: the noise model.
        normals: optional (H, W, 3) camera-frame normals of the clean surface (any length,
            either orientation; 0 = unknown); without them the incidence angle comes from the
            depth.
        rgb: optional (H, W, 3) uint8 clean image of the same view, for ``dark_dropout_prob``.

    Returns:
        (H, W) float32 noisy depth, metres, 0 = missing; a new array.
    """
    depth_m = check_depth_m(depth_m)
    K = check_intrinsics(K)
    check_rng(rng)
    _check_config(config, SensorNoiseConfig)
    if normals is not None:
        normals = _check_normals(normals, depth_m.shape)
    if config.dark_dropout_prob > 0:
        if rgb is None:
            raise ValueError("SensorNoiseConfig.dark_dropout_prob > 0 needs rgb, the clean image of the view")
        rgb = np.asarray(rgb)
        if rgb.shape != depth_m.shape + (3,) or rgb.dtype != np.uint8:
            raise ValueError(
                f"rgb must be uint8 {depth_m.shape + (3,)} (the depth's size), got {rgb.dtype} {rgb.shape}"
            )
    cfg = config
    h, w = depth_m.shape
    valid = np.isfinite(depth_m) & (depth_m > 0)
    z = np.where(valid, depth_m, 0).astype(np.float32)

    # incidence angle and discontinuities, from the clean depth
    tan_edge = math.tan(cfg.edge_angle_rad)
    use_angle = cfg.use_incidence_angle and (cfg.axial_angle_coeff > 0 or cfg.lateral_angle_coeff_px > 0)
    need_cos = use_angle or cfg.grazing_dropout_prob > 0
    need_edges = (
        (cfg.lateral_sigma_px > 0 and cfg.lateral_band_px > 0)
        or (cfg.edge_dropout_prob > 0 and cfg.edge_dropout_band_px > 0)
        or cfg.flying_pixel_prob > 0
    )
    cos2 = None
    edge = None
    if need_cos and normals is None:
        cos2, jump_u, jump_v = _cos2_incidence_from_depth(z, K, tan_edge)
        edge = _discontinuity_pixels(jump_u, jump_v) & valid
    else:
        if need_cos:
            cos2 = _cos2_incidence_from_normals(normals, K)
        if need_edges:
            jump_u = _steps(z, 1, K[0, 0], tan_edge)[2]
            jump_v = _steps(z, 0, K[1, 1], tan_edge)[2]
            edge = _discontinuity_pixels(jump_u, jump_v) & valid

    def theta_of(index: np.ndarray) -> np.ndarray:
        return np.minimum(np.arccos(np.sqrt(cos2.ravel()[index])), np.float32(cfg.max_incidence_rad))

    out = z.copy()
    flat = out.ravel()

    # 2. lateral noise: nearest-pixel resample at jittered positions in the edge band
    if cfg.lateral_sigma_px > 0 and cfg.lateral_band_px > 0:
        # only valid pixels move; a missing one stays missing even next to a surface
        index = np.flatnonzero(_band(edge, cfg.lateral_band_px) & valid)
        sigma_l = np.full(index.size, cfg.lateral_sigma_px, np.float32)
        if use_angle and cfg.lateral_angle_coeff_px > 0:
            theta = theta_of(index)
            sigma_l += np.float32(cfg.lateral_angle_coeff_px) * theta / (np.float32(math.pi / 2) - theta)
        jitter = rng.standard_normal((2, index.size), dtype=np.float32) * sigma_l
        src_v = np.clip(np.rint(index // w + jitter[1]), 0, h - 1).astype(np.intp)
        src_u = np.clip(np.rint(index % w + jitter[0]), 0, w - 1).astype(np.intp)
        src = src_v * w + src_u
        flat[index] = z.ravel()[src]
        if cos2 is not None:
            # the displaced measurement carries the surface it came from
            cos2 = cos2.copy()
            cos2.ravel()[index] = cos2.ravel()[src]

    # missing so far: the input's holes and pixels that took a missing neighbour's depth
    missing = ~valid | (out == 0)

    # 3. axial noise sigma_z(z, theta) N(0, 1)
    if cfg.axial_a_m > 0 or cfg.axial_b_per_m > 0 or (use_angle and cfg.axial_angle_coeff > 0):
        sigma = cfg.axial_a_m + cfg.axial_b_per_m * np.square(out - np.float32(cfg.axial_z0_m))
        sigma = sigma.astype(np.float32, copy=False)
        if use_angle and cfg.axial_angle_coeff > 0:
            steep = np.flatnonzero((cos2 < math.cos(cfg.axial_angle_from_rad) ** 2).ravel() & (flat > 0))
            theta = theta_of(steep)
            sigma.ravel()[steep] += (
                np.float32(cfg.axial_angle_coeff)
                / np.sqrt(flat[steep])
                * np.square(theta / (np.float32(math.pi / 2) - theta))
            )
        out += sigma * rng.standard_normal((h, w), dtype=np.float32)

    # 3b. flying pixels: a discontinuity pixel mixes its depth with the neighbour's across it
    if cfg.flying_pixel_prob > 0:
        index = np.flatnonzero(edge & valid & ~missing)
        index = index[rng.random(index.size) < cfg.flying_pixel_prob]
        other = _across(z, valid).ravel()[index]
        mix = rng.random(index.size, dtype=np.float32)
        flat[index] += mix * (other - z.ravel()[index])

    # 4. dropouts at discontinuities
    if cfg.edge_dropout_prob > 0 and cfg.edge_dropout_band_px > 0:
        index = np.flatnonzero(_band(edge, cfg.edge_dropout_band_px))
        missing.ravel()[index[rng.random(index.size) < cfg.edge_dropout_prob]] = True

    # 5. dropouts at grazing incidence
    if cfg.grazing_dropout_prob > 0:
        index = np.flatnonzero(cos2.ravel() < math.cos(cfg.grazing_angle_rad) ** 2)
        missing.ravel()[index[rng.random(index.size) < cfg.grazing_dropout_prob]] = True

    # 5b. the projector's shadow (no draw: geometry only)
    if cfg.projector_offset_m != 0:
        missing |= projector_shadow(z, K, cfg.projector_offset_m)

    # 6. holes
    lo, hi = cfg.hole_count
    if hi > 0:
        holes = np.zeros((h, w), np.uint8)
        for _ in range(int(rng.integers(lo, hi + 1))):
            cu, cv = rng.uniform(0, w), rng.uniform(0, h)
            ru, rv = rng.uniform(*cfg.hole_radius_px, size=2)
            angle = rng.uniform(0.0, 180.0)
            cv2.ellipse(
                holes, (int(cu), int(cv)), (max(1, round(ru)), max(1, round(rv))), angle, 0, 360, 1, thickness=-1
            )
        missing |= holes.view(bool)

    # 7. speckle: a binomial count of uniform pixels is much cheaper than an (H, W) uniform draw
    if cfg.speckle_prob > 0:
        count = rng.binomial(h * w, cfg.speckle_prob)
        missing.ravel()[rng.integers(0, h * w, size=count)] = True

    # 7b. dark surfaces: too little light returns
    if cfg.dark_dropout_prob > 0:
        luma = rgb.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
        index = np.flatnonzero(luma < cfg.dark_threshold_dn)
        p_drop = cfg.dark_dropout_prob * (1.0 - luma.ravel()[index] / np.float32(cfg.dark_threshold_dn))
        missing.ravel()[index[rng.random(index.size) < p_drop]] = True

    # 8a. systematic depth error (a calibration bias, the same every frame)
    if cfg.depth_bias_m or cfg.depth_scale_error or cfg.depth_bias_quadratic_per_m:
        measured = out > 0
        out = np.where(
            measured,
            out
            + np.float32(cfg.depth_bias_m)
            + np.float32(cfg.depth_scale_error) * out
            + np.float32(cfg.depth_bias_quadratic_per_m) * np.square(out),
            out,
        ).astype(np.float32, copy=False)

    # 8b. multipath: creases measured too far (no draw; from the clean depth)
    if cfg.multipath_gain > 0:
        bias = np.float32(cfg.multipath_gain) * concavity(z, K, cfg.multipath_radius_px, cfg.edge_angle_rad)
        out = np.where(out > 0, out + bias, out).astype(np.float32, copy=False)

    # 8. quantisation
    if cfg.quantisation == "mm":
        per_step = np.float32(1.0 / cfg.quantisation_step_m)
        out = np.rint(out * per_step) / per_step
    elif cfg.quantisation == "disparity":
        fb = np.float32(K[0, 0] * cfg.disparity_baseline_m)
        step = np.float32(cfg.disparity_step_px)
        with np.errstate(divide="ignore", invalid="ignore"):
            disparity = np.rint(fb / out / step) * step
            out = np.where(disparity > 0, fb / disparity, 0)

    # 9. range limit (also drops depths that the noise pushed to <= 0)
    missing |= ~((out >= cfg.min_depth_m) & (out <= cfg.max_depth_m) & (out > 0))
    out[missing] = 0
    return out.astype(np.float32, copy=False)


# --------------------------------------------------------------------------------------
# images
# --------------------------------------------------------------------------------------
def _motion_kernel(length: int, angle_rad: float) -> np.ndarray:
    """A normalised line kernel of ``length`` px through the centre at ``angle_rad``."""
    size = length if length % 2 == 1 else length + 1
    kernel = np.zeros((size, size), np.float32)
    c = size // 2
    du, dv = 0.5 * (length - 1) * math.cos(angle_rad), 0.5 * (length - 1) * math.sin(angle_rad)
    # cv2.line with shift=4 draws at 1/16 px so short kernels keep their angle
    p0 = (round((c - du) * 16), round((c - dv) * 16))
    p1 = (round((c + du) * 16), round((c + dv) * 16))
    cv2.line(kernel, p0, p1, 1.0, thickness=1, lineType=cv2.LINE_AA, shift=4)
    return kernel / kernel.sum()


def apply_photometric_noise(
    rgb: np.ndarray, rng: np.random.Generator, config: PhotometricNoiseConfig = PhotometricNoiseConfig()
) -> np.ndarray:
    """Camera-like image noise: exposure, vignetting, blur, read + shot noise, colour and white
    balance, JPEG (module docstring).

    Pure: ``rgb`` is not modified; the same ``rng`` state gives the same output.

    Args:
        rgb: (H, W, 3) uint8 image.
        rng: the random generator.
        config: the noise model.

    Returns:
        (H, W, 3) uint8, a new array.
    """
    if not isinstance(rgb, np.ndarray):
        raise TypeError(f"rgb must be an (H, W, 3) uint8 numpy array, got {type(rgb).__name__}")
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[0] == 0 or rgb.shape[1] == 0:
        raise ValueError(f"rgb must have shape (H, W, 3), got {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise TypeError(f"rgb must be uint8 (0-255), got {rgb.dtype}")
    check_rng(rng)
    _check_config(config, PhotometricNoiseConfig)
    cfg = config
    image = rgb.astype(np.float32)
    if cfg.exposure_ev > 0:
        image = image * np.float32(2.0 ** rng.uniform(-cfg.exposure_ev, cfg.exposure_ev))
    if cfg.vignetting > 0:
        h, w = image.shape[:2]
        v, u = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = (np.square(u - (w - 1) / 2) + np.square(v - (h - 1) / 2)) / np.float32(
            ((w - 1) / 2) ** 2 + ((h - 1) / 2) ** 2
        )
        image = image * (1.0 - np.float32(cfg.vignetting) * r2)[:, :, None]
    if cfg.defocus_sigma_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), sigmaX=cfg.defocus_sigma_px, borderType=cv2.BORDER_REFLECT)
    if cfg.motion_blur_px > 1:
        kernel = _motion_kernel(cfg.motion_blur_px, rng.uniform(0.0, math.pi))
        image = cv2.filter2D(image, -1, kernel, borderType=cv2.BORDER_REFLECT)
    if cfg.read_noise_sigma > 0 or cfg.shot_noise_gain > 0:
        variance = np.float32(cfg.shot_noise_gain) * np.maximum(image, 0) + np.float32(cfg.read_noise_sigma**2)
        image = image + np.sqrt(variance) * rng.standard_normal(image.shape, dtype=np.float32)
    if cfg.channel_gain_sigma > 0:
        gain = 1.0 + cfg.channel_gain_sigma * rng.standard_normal(3)
        image = image * np.maximum(gain, 0).astype(np.float32)
    if cfg.white_balance_shift > 0:
        t = rng.uniform(-cfg.white_balance_shift, cfg.white_balance_shift)
        image = image * np.array([1.0 + t, 1.0, 1.0 - t], np.float32)
    out = np.clip(np.rint(image), 0, 255).astype(np.uint8)
    if cfg.jpeg_quality is not None:
        ok, buffer = cv2.imencode(
            ".jpg", cv2.cvtColor(out, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality]
        )
        if not ok:  # pragma: no cover - OpenCV always encodes a valid uint8 image
            raise RuntimeError("cv2.imencode failed to JPEG-encode the image")
        out = cv2.cvtColor(cv2.imdecode(buffer, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    return out


# --------------------------------------------------------------------------------------
# measurement
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DepthNoiseStats:
    """Noise of a depth map per clean-depth bin: bin b holds clean depths in [edges[b], edges[b+1]).

    Attributes:
        edges_m: (B + 1,) bin edges, metres (the last bin includes its upper edge).
        count: (B,) int64 pixels valid in both maps.
        missing_fraction: (B,) share of the clean-valid pixels that are missing in the noisy map.
        mean_m: (B,) mean of noisy - clean over ``count`` pixels, metres (NaN if none).
        std_m: (B,) standard deviation (ddof 0) of noisy - clean, metres (NaN if none).
    """

    edges_m: np.ndarray
    count: np.ndarray
    missing_fraction: np.ndarray
    mean_m: np.ndarray
    std_m: np.ndarray

    def format_table(self) -> str:
        """The stats as a plain-text table in millimetres (for reports and docs)."""
        lines = ["clean depth [m]    pixels  missing %  mean [mm]  std [mm]"]
        for b in range(len(self.count)):
            lines.append(
                f"[{self.edges_m[b]:5.2f}, {self.edges_m[b + 1]:5.2f})  {self.count[b]:8d}  "
                f"{100 * self.missing_fraction[b]:9.2f}  {1000 * self.mean_m[b]:9.3f}  {1000 * self.std_m[b]:8.3f}"
            )
        return "\n".join(lines)


def depth_noise_stats(clean_m: np.ndarray, noisy_m: np.ndarray, bins: int | np.ndarray = 10) -> DepthNoiseStats:
    """Measure the noise of ``noisy_m`` against ``clean_m`` per clean-depth bin.

    Args:
        clean_m: (H, W) float32 clean depth, metres, 0 = missing.
        noisy_m: (H, W) float32 noisy depth of the same view, metres, 0 = missing.
        bins: number of equal bins over the clean depth range, or (B + 1,) increasing edges (m).

    Returns:
        :class:`DepthNoiseStats`; pixels missing in ``clean_m`` or outside the bins are ignored.
    """
    clean_m = check_depth_m(clean_m, "clean_m")
    noisy_m = check_depth_m(noisy_m, "noisy_m")
    if clean_m.shape != noisy_m.shape:
        raise ValueError(f"noisy_m must have the shape of clean_m {clean_m.shape}, got {noisy_m.shape}")
    clean = clean_m.astype(np.float64).ravel()
    noisy = noisy_m.astype(np.float64).ravel()
    clean_ok = np.isfinite(clean) & (clean > 0)
    if is_int(bins):
        if bins < 1:
            raise ValueError(f"bins must be >= 1 or a sequence of edges, got {bins}")
        if not clean_ok.any():
            raise ValueError("clean_m has no valid depth to choose bins from; pass the bin edges")
        edges = np.linspace(clean[clean_ok].min(), clean[clean_ok].max(), int(bins) + 1)
    else:
        edges = np.asarray(bins, dtype=np.float64)
        if edges.ndim != 1 or edges.size < 2 or not np.all(np.isfinite(edges)) or not np.all(np.diff(edges) > 0):
            raise ValueError(f"bins must be an int or >= 2 finite, increasing edges in metres, got {bins!r}")
    n_bins = edges.size - 1
    which = np.searchsorted(edges, clean, side="right") - 1
    which[clean == edges[-1]] = n_bins - 1  # the last bin is closed
    inside = clean_ok & (which >= 0) & (which < n_bins)
    both = inside & np.isfinite(noisy) & (noisy > 0)
    total = np.bincount(which[inside], minlength=n_bins)
    count = np.bincount(which[both], minlength=n_bins)
    error = noisy[both] - clean[both]
    with np.errstate(divide="ignore", invalid="ignore"):
        mean = np.bincount(which[both], weights=error, minlength=n_bins) / count
        # two-pass variance: the mean is far larger than the noise for a biased map
        residual = error - mean[which[both]]
        std = np.sqrt(np.bincount(which[both], weights=residual * residual, minlength=n_bins) / count)
        missing = 1.0 - count / total
    return DepthNoiseStats(
        edges_m=edges, count=count.astype(np.int64), missing_fraction=missing, mean_m=mean, std_m=std
    )
