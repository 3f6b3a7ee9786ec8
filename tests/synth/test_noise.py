"""Tests of the sensor noise model (SPEC §6): each effect alone on a surface whose exact depth
and normals are known (analytic planes and the analytic tabletop), then the whole model."""

import math

import cv2
import numpy as np
import pytest

from uni6d.synth.analytic import AnalyticScene, default_scene, punch_holes, render_scene
from uni6d.synth.noise import (
    PhotometricNoiseConfig,
    SensorNoiseConfig,
    apply_depth_noise,
    apply_photometric_noise,
    axial_noise_sigma,
    depth_noise_stats,
    incidence_angles,
    projector_shadow,
)

F = 200.0


def _K(h: int, w: int, f: float = F, skew: float = 0.0) -> np.ndarray:
    return np.array([[f, skew, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])


def _plane(h: int, w: int, tilt_deg: float = 0.0, z: float = 1.0, f: float = F, skew: float = 0.0):
    """A plane through (0, 0, z) whose normal is tilted by ``tilt_deg`` about the x axis."""
    t = math.radians(tilt_deg)
    normal = (0.0, math.sin(t), -math.cos(t))
    scene = AnalyticScene(K=_K(h, w, f, skew), height=h, width=w, plane_point=(0.0, 0.0, z), plane_normal=normal)
    return render_scene(scene)


def _exact_incidence(r) -> np.ndarray:
    h, w = r.depth_m.shape
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(r.K).T
    cos = np.abs((rays * r.normals).sum(-1)) / np.linalg.norm(rays, axis=-1)
    return np.arccos(np.clip(cos, 0.0, 1.0))


def _nguyen_sigma(z, theta=None):
    # Nguyen et al. 2012 eqs. 5-6, written out independently of the module
    sigma = 0.0012 + 0.0019 * (z - 0.4) ** 2
    if theta is not None:
        sigma = sigma + np.where(theta > math.pi / 3, 0.0001 / np.sqrt(z) * theta**2 / (math.pi / 2 - theta) ** 2, 0.0)
    return sigma


# --------------------------------------------------------------------------------------
# axial noise
# --------------------------------------------------------------------------------------
def test_axial_std_per_distance_matches_nguyen_within_20_percent():
    # the acceptance criterion, with the default model (quantisation and dropouts on)
    distances = (0.5, 1.0, 1.5, 2.0)
    rng = np.random.default_rng(0)
    clean = [np.full((120, 160), z, np.float32) for z in distances]
    noisy = [apply_depth_noise(c, _K(120, 160), rng) for c in clean]
    stats = depth_noise_stats(np.hstack(clean), np.hstack(noisy), bins=[0.25, 0.75, 1.25, 1.75, 2.25])
    for b, z in enumerate(distances):
        sigma = 0.0012 + 0.0019 * (z - 0.4) ** 2
        assert stats.count[b] > 15000  # dropouts and holes leave most pixels
        assert abs(stats.std_m[b] / sigma - 1) < 0.2
        # tighter: 1 mm rounding adds step^2 / 12 to the variance, the rest is sampling error
        assert abs(stats.std_m[b] / math.sqrt(sigma**2 + 1e-6 / 12) - 1) < 0.05
        assert abs(stats.mean_m[b]) < 0.2 * sigma + 0.5e-3
        assert abs(stats.mean_m[b]) < 5 * sigma / math.sqrt(stats.count[b]) + 1e-5


def test_axial_angle_term_and_its_switch():
    # a plane at 68-72 deg incidence: above Nguyen's 60 deg, below the 75 deg grazing dropouts
    r = _plane(64, 80, tilt_deg=70.0, f=1000.0)
    theta = _exact_incidence(r)
    assert theta.min() > math.radians(67) and theta.max() < math.radians(73)
    z = r.depth_m.astype(float)
    with_angle = _nguyen_sigma(z, theta)
    without = _nguyen_sigma(z)
    assert with_angle.mean() > 1.6 * without.mean()  # the term matters here
    cfg = SensorNoiseConfig.off(axial_a_m=0.0012, axial_b_per_m=0.0019, use_incidence_angle=True)
    residuals = {True: [], False: []}
    for seed in range(3):
        for flag in (True, False):
            noisy = apply_depth_noise(
                r.depth_m,
                r.K,
                np.random.default_rng(seed),
                cfg if flag else SensorNoiseConfig.off(axial_a_m=0.0012, axial_b_per_m=0.0019),
            )
            residuals[flag].append((noisy - z) / (with_angle if flag else without))
    assert abs(np.std(residuals[True]) - 1) < 0.05
    assert abs(np.std(residuals[False]) - 1) < 0.05
    np.testing.assert_allclose(axial_noise_sigma(z, theta, SensorNoiseConfig()), with_angle, rtol=1e-12)
    np.testing.assert_allclose(axial_noise_sigma(z, theta, SensorNoiseConfig(use_incidence_angle=False)), without)


def test_axial_sigma_clips_the_angle_and_is_arithmetic():
    cfg = SensorNoiseConfig()
    # 0.0012 + 0.0019 * 0.6^2 at 1 m; at 89 deg the angle is clipped to 80 deg (64 = 8^2)
    assert axial_noise_sigma(1.0, 0.0, cfg) == pytest.approx(0.0012 + 0.0019 * 0.36)
    assert axial_noise_sigma(1.0, math.radians(89), cfg) == pytest.approx(0.0012 + 0.0019 * 0.36 + 0.0001 * 64)
    assert axial_noise_sigma(1.0, math.radians(59), cfg) == pytest.approx(0.0012 + 0.0019 * 0.36)


# --------------------------------------------------------------------------------------
# incidence angle from depth
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("skew", [0.0, 15.0])
def test_incidence_from_depth_is_exact_on_planes(skew):
    r = _plane(48, 64, tilt_deg=55.0, z=0.8, skew=skew)
    exact = _exact_incidence(r)
    assert np.degrees(np.abs(incidence_angles(r.depth_m, r.K) - exact)).max() < 0.05
    assert np.degrees(np.abs(incidence_angles(r.depth_m, r.K, r.normals) - exact)).max() < 0.01


def test_incidence_from_depth_does_not_straddle_discontinuities():
    # fronto-parallel step 1 m | 2 m: a central difference would call the edge pixels grazing
    depth = np.ones((32, 32), np.float32)
    depth[:, 16:] = 2.0
    K = _K(32, 32)
    theta = incidence_angles(depth, K)
    # the exact incidence on a fronto-parallel plane is the ray's angle to the optical axis
    u, v = np.meshgrid(np.arange(32.0), np.arange(32.0))
    exact = np.arctan(np.hypot((u - K[0, 2]) / F, (v - K[1, 2]) / F))
    assert np.degrees(np.abs(theta - exact)).max() < 0.01


# --------------------------------------------------------------------------------------
# quantisation and range
# --------------------------------------------------------------------------------------
def test_mm_quantisation_gives_multiples_of_a_millimetre():
    clean = np.random.default_rng(1).uniform(0.3, 3.0, (40, 50)).astype(np.float32)
    out = apply_depth_noise(clean, _K(40, 50), np.random.default_rng(0), SensorNoiseConfig.off(quantisation="mm"))
    mm = out.astype(np.float64) * 1000
    assert np.abs(mm - np.rint(mm)).max() < 1e-3
    assert np.abs(out - clean).max() <= 0.5e-3 + 1e-6
    assert np.abs(out - clean).max() > 0.4e-3  # it does round


def test_disparity_quantisation_step_grows_with_depth_squared():
    cfg = SensorNoiseConfig.off(quantisation="disparity")
    K = _K(40, 50, f=580.0)
    clean = np.linspace(0.5, 3.0, 2000, dtype=np.float32).reshape(40, 50)
    out = apply_depth_noise(clean, K, np.random.default_rng(0), cfg)
    fb = 580.0 * 0.075
    levels = fb / out.astype(np.float64) / 0.125
    assert np.abs(levels - np.rint(levels)).max() < 1e-3
    # the step at z is z^2 * 0.125 / (f B): 2.87 mm at 1 m, rounding moves at most half of it
    half_step = clean.astype(np.float64) ** 2 * 0.125 / fb / 2
    assert np.all(np.abs(out - clean) <= half_step * 1.01 + 1e-6)
    # the ramp samples every far level (1.25 mm apart < 25 mm step) but skips near ones
    near, far = np.unique(out[clean < 0.6]), np.unique(out[clean > 2.9])
    assert np.diff(near).min() == pytest.approx(0.5**2 * 0.125 / fb, rel=0.02)
    assert np.diff(far).mean() == pytest.approx(2.95**2 * 0.125 / fb, rel=0.02)


def test_range_limit_zeroes_out_of_range_pixels():
    clean = np.linspace(0.3, 2.0, 40 * 50, dtype=np.float32).reshape(40, 50)
    cfg = SensorNoiseConfig.off(min_depth_m=0.5, max_depth_m=1.5)
    out = apply_depth_noise(clean, _K(40, 50), np.random.default_rng(0), cfg)
    inside = (clean >= 0.5) & (clean <= 1.5)
    np.testing.assert_array_equal(out[inside], clean[inside])
    assert np.all(out[~inside] == 0)
    assert (~inside).sum() > 500


# --------------------------------------------------------------------------------------
# dropouts and holes
# --------------------------------------------------------------------------------------
def test_grazing_dropout_fraction_matches_probability():
    cfg = SensorNoiseConfig.off(grazing_dropout_prob=0.6)
    steep = _plane(64, 80, tilt_deg=80.0, f=1000.0)  # incidence 77.7-82.3 deg > 75
    assert _exact_incidence(steep).min() > math.radians(76)
    for normals in (None, steep.normals):
        out = apply_depth_noise(steep.depth_m, steep.K, np.random.default_rng(0), cfg, normals=normals)
        assert abs((out == 0).mean() - 0.6) < 0.03  # 5120 pixels: 3 sd is 0.021
    below = _plane(64, 80, tilt_deg=70.0, f=1000.0)
    assert (apply_depth_noise(below.depth_m, below.K, np.random.default_rng(0), cfg) == 0).sum() == 0
    front = _plane(64, 80, tilt_deg=0.0)
    assert (apply_depth_noise(front.depth_m, front.K, np.random.default_rng(0), cfg) == 0).sum() == 0


def _label_boundary(labels: np.ndarray) -> np.ndarray:
    edge = np.zeros(labels.shape, bool)
    du, dv = labels[:, 1:] != labels[:, :-1], labels[1:, :] != labels[:-1, :]
    edge[:, 1:] |= du
    edge[:, :-1] |= du
    edge[1:, :] |= dv
    edge[:-1, :] |= dv
    return edge


def _big_jumps(depth: np.ndarray, rel: float = 0.1) -> np.ndarray:
    """Both pixels of 4-neighbour pairs whose depths differ by more than ``rel`` of the nearer."""
    edge = np.zeros(depth.shape, bool)
    ju = np.abs(np.diff(depth, axis=1)) > rel * np.minimum(depth[:, 1:], depth[:, :-1])
    jv = np.abs(np.diff(depth, axis=0)) > rel * np.minimum(depth[1:], depth[:-1])
    edge[:, 1:] |= ju
    edge[:, :-1] |= ju
    edge[1:, :] |= jv
    edge[:-1, :] |= jv
    return edge


def test_edge_dropouts_concentrate_at_depth_discontinuities():
    r = render_scene(default_scene(120, 160))
    cfg = SensorNoiseConfig.off(edge_dropout_prob=0.7, edge_dropout_band_px=2)
    out = apply_depth_noise(r.depth_m, r.K, np.random.default_rng(0), cfg)
    missing = out == 0
    # every discontinuity lies on a label boundary: nothing drops further than the band from one
    allowed = cv2.dilate(_label_boundary(r.labels).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert not np.any(missing & ~allowed)
    jumps = _big_jumps(r.depth_m)
    assert jumps.sum() > 100
    assert abs(missing[jumps].mean() - 0.7) < 0.08
    # the band is 2 px on each side: the second pixel away from a jump drops too
    second = cv2.dilate(jumps.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & ~jumps
    assert missing[second].mean() > 0.3
    assert missing[~allowed].mean() == 0 and (~allowed).sum() > 10000


def test_holes_count_and_size():
    flat = np.ones((200, 200), np.float32)
    K = _K(200, 200)
    one = apply_depth_noise(
        flat, K, np.random.default_rng(3), SensorNoiseConfig.off(hole_count=(1, 1), hole_radius_px=(6, 6))
    )
    n, _, stats, _ = cv2.connectedComponentsWithStats((one == 0).astype(np.uint8), connectivity=8)
    assert n - 1 == 1
    area = stats[1, cv2.CC_STAT_AREA]
    assert 0.8 * math.pi * 36 < area < 1.3 * math.pi * 36
    counts = []
    for seed in range(12):
        cfg = SensorNoiseConfig.off(hole_count=(2, 5), hole_radius_px=(3, 6))
        out = apply_depth_noise(flat, K, np.random.default_rng(seed), cfg)
        n, _, stats, _ = cv2.connectedComponentsWithStats((out == 0).astype(np.uint8), connectivity=8)
        counts.append(n - 1)
        assert 1 <= n - 1 <= 5
        # an unmerged hole spans at most 2 * 6 + 1 px and covers at least ~pi * 3^2
        sizes = stats[1:, cv2.CC_STAT_AREA]
        assert sizes.min() > 0.7 * math.pi * 9
    assert 2.5 < np.mean(counts) <= 3.5 + 0.5
    none = apply_depth_noise(flat, K, np.random.default_rng(0), SensorNoiseConfig.off(hole_count=(0, 0)))
    assert np.all(none == 1)


def test_speckle_fraction():
    flat = np.ones((200, 200), np.float32)
    out = apply_depth_noise(flat, _K(200, 200), np.random.default_rng(0), SensorNoiseConfig.off(speckle_prob=0.05))
    # the binomial count lands on distinct pixels up to a few collisions (~2.5 % of 0.05)
    assert abs((out == 0).mean() - 0.05 * (1 - 0.025)) < 0.004


# --------------------------------------------------------------------------------------
# lateral noise
# --------------------------------------------------------------------------------------
def test_lateral_noise_displaces_edge_pixels_with_sigma_08_px():
    # a vertical step 1 m | 2 m: a pixel d columns from the edge takes the other side's depth
    # when its jitter du crosses d - 1/2, P = 1 - Phi((d - 0.5) / 0.8): 0.266 at d = 1, 0.030 at d = 2
    depth = np.ones((512, 32), np.float32)
    depth[:, 16:] = 2.0
    cfg = SensorNoiseConfig.off(lateral_sigma_px=0.8, lateral_band_px=2)
    out = apply_depth_noise(depth, _K(512, 32), np.random.default_rng(0), cfg)
    flipped = out != depth
    assert set(np.unique(out)) <= {1.0, 2.0}  # nearest resample: never a blend of both sides
    p1 = 1 - 0.5 * (1 + math.erf(0.5 / 0.8 / math.sqrt(2)))
    p2 = 1 - 0.5 * (1 + math.erf(1.5 / 0.8 / math.sqrt(2)))
    assert abs(flipped[:, [15, 16]].mean() - p1) < 0.04  # 1024 pixels: 3 sd = 0.041
    assert abs(flipped[:, [14, 17]].mean() - p2) < 0.02
    assert not flipped[:, :14].any() and not flipped[:, 18:].any()  # outside the band


def test_lateral_noise_on_the_tabletop_only_copies_nearby_depths():
    r = render_scene(default_scene(120, 160))
    # sigma_L grows with the incidence (Nguyen's 0.035 theta / (pi/2 - theta) px); no axial noise
    cfg = SensorNoiseConfig.off(
        lateral_sigma_px=0.8, lateral_band_px=2, use_incidence_angle=True, axial_angle_coeff=0.0
    )
    out = apply_depth_noise(r.depth_m, r.K, np.random.default_rng(0), cfg)
    changed = out != r.depth_m
    assert changed.sum() > 50
    allowed = cv2.dilate(_label_boundary(r.labels).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert not np.any(changed & ~allowed)
    # each changed value is a clean depth of a pixel within 5 px (the clip of 6 sigma)
    v, u = np.nonzero(changed)
    for vi, ui in zip(v[:200], u[:200]):
        window = r.depth_m[max(vi - 5, 0) : vi + 6, max(ui - 5, 0) : ui + 6]
        assert np.any(window == out[vi, ui])


# --------------------------------------------------------------------------------------
# the whole model
# --------------------------------------------------------------------------------------
def test_missing_stays_missing_and_inputs_are_untouched():
    r = render_scene(default_scene(120, 160))
    holed = punch_holes(r.depth_m, r.labels, seed=2)
    holed[5, 7] = np.nan
    before = holed.copy()
    out = apply_depth_noise(holed, r.K, np.random.default_rng(0))
    assert out.dtype == np.float32 and out.shape == holed.shape
    np.testing.assert_array_equal(holed, before)
    assert np.all(out[(np.nan_to_num(holed) == 0)] == 0)
    assert np.all(np.isfinite(out))
    assert (out > 0).mean() > 0.5


def test_deterministic_given_the_rng_state():
    r = render_scene(default_scene(60, 80))
    a = apply_depth_noise(r.depth_m, r.K, np.random.default_rng(7), normals=r.normals)
    b = apply_depth_noise(r.depth_m, r.K, np.random.default_rng(7), normals=r.normals)
    c = apply_depth_noise(r.depth_m, r.K, np.random.default_rng(8), normals=r.normals)
    np.testing.assert_array_equal(a, b)
    assert np.mean(a != c) > 0.3


def test_off_is_the_identity():
    r = render_scene(default_scene(60, 80))
    out = apply_depth_noise(r.depth_m, r.K, np.random.default_rng(0), SensorNoiseConfig.off())
    np.testing.assert_array_equal(out, r.depth_m)
    assert out is not r.depth_m


def _box_before_a_wall(h=60, w=120, z_near=0.5, z_far=1.0, cols=(50, 70)):
    """A wall at z_far with a box face at z_near over the columns ``cols`` (all rows)."""
    depth = np.full((h, w), z_far, np.float32)
    depth[:, cols[0] : cols[1]] = z_near
    return depth, _K(h, w, f=500.0)


@pytest.mark.parametrize("offset", [0.075, -0.075])
def test_projector_shadow_falls_away_from_the_projector_with_its_width(offset):
    depth, K = _box_before_a_wall()
    width = 500.0 * abs(offset) * (1 / 0.5 - 1 / 1.0)  # f b (1/z_near - 1/z_far) = 37.5 px
    shadow = projector_shadow(depth, K, offset)
    assert not shadow[:, 50:70].any()  # the box itself is lit
    rows = shadow.sum(0) == 60  # the same in every row
    cols = np.flatnonzero(rows)
    # the half-pixel tolerance of the test takes up to 2 px off the band (measured: 36 px)
    if offset > 0:  # projector to the right: the shadow left of the box
        assert cols.max() == 49 and width - 2 <= len(cols) <= width
    else:
        assert cols.min() == 70 and width - 2 <= len(cols) <= width
    assert shadow.sum() == rows.sum() * 60
    # in the noise model: those pixels go missing, nothing else does, no draw is made
    cfg = SensorNoiseConfig.off(projector_offset_m=offset)
    rng = np.random.default_rng(0)
    out = apply_depth_noise(depth, K, rng, cfg)
    np.testing.assert_array_equal(out == 0, shadow)
    assert rng.random() == np.random.default_rng(0).random()
    assert not projector_shadow(np.full((8, 8), 1.0, np.float32), K, offset).any()  # a flat wall casts none


def test_flying_pixels_lie_between_the_two_surfaces_at_discontinuities_only():
    depth, K = _box_before_a_wall()
    cfg = SensorNoiseConfig.off(flying_pixel_prob=0.6)
    out = apply_depth_noise(depth, K, np.random.default_rng(3), cfg)
    moved = out != depth
    edge_cols = [49, 50, 69, 70]  # both pixels of each jump pair
    assert not moved[:, [c for c in range(120) if c not in edge_cols]].any()
    assert abs(moved[:, edge_cols].mean() - 0.6) < 0.1
    assert np.all((out[moved] > 0.5) & (out[moved] < 1.0))  # between the box and the wall
    np.testing.assert_array_equal(apply_depth_noise(depth, K, np.random.default_rng(3), SensorNoiseConfig.off()), depth)


def test_systematic_depth_error_is_the_formula_on_measured_pixels():
    depth, K = _box_before_a_wall()
    depth[0, 0] = 0.0
    cfg = SensorNoiseConfig.off(depth_bias_m=0.002, depth_scale_error=0.01, depth_bias_quadratic_per_m=0.003)
    out = apply_depth_noise(depth, K, np.random.default_rng(0), cfg)
    z = depth.astype(np.float64)
    expected = np.where(z > 0, z + 0.002 + 0.01 * z + 0.003 * z**2, 0.0)
    np.testing.assert_allclose(out, expected, atol=1e-6)
    assert out[0, 0] == 0
    with pytest.raises(ValueError, match="depth_scale_error must be a number > -1"):
        SensorNoiseConfig(depth_scale_error=-1.0)


def test_dark_surfaces_drop_out_by_their_luminance():
    depth = np.full((100, 120), 0.8, np.float32)
    K = _K(100, 120)
    rgb = np.full((100, 120, 3), 200, np.uint8)
    rgb[:, :40] = 0  # black: p = 0.6
    rgb[:, 40:80] = 20  # Y = 20 of the threshold 40: p = 0.6 * 0.5
    cfg = SensorNoiseConfig.off(dark_dropout_prob=0.6, dark_threshold_dn=40.0)
    out = apply_depth_noise(depth, K, np.random.default_rng(0), cfg, rgb=rgb)
    missing = out == 0
    assert abs(missing[:, :40].mean() - 0.6) < 0.05 and abs(missing[:, 40:80].mean() - 0.3) < 0.05
    assert not missing[:, 80:].any()
    with pytest.raises(ValueError, match="dark_dropout_prob > 0 needs rgb"):
        apply_depth_noise(depth, K, np.random.default_rng(0), cfg)
    with pytest.raises(ValueError, match="rgb must be uint8"):
        apply_depth_noise(depth, K, np.random.default_rng(0), cfg, rgb=rgb[:50])


def test_depth_noise_stats_hand_case():
    clean = np.array([[1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 2.0, 0.0]], np.float32)
    noisy = np.array([[1.001, 0.999, 1.003, 0.0, 2.01, 2.01, 2.01, 1.0]], np.float32)
    s = depth_noise_stats(clean, noisy, bins=[0.5, 1.5, 2.5, 3.5])
    np.testing.assert_array_equal(s.count, [3, 3, 0])
    np.testing.assert_allclose(s.missing_fraction[:2], [0.25, 0.0])
    np.testing.assert_allclose(s.mean_m[:2], [0.001, 0.01], atol=1e-6)
    np.testing.assert_allclose(s.std_m[:2], [np.std([0.001, -0.001, 0.003]), 0.0], atol=1e-6)
    assert np.isnan(s.mean_m[2]) and np.isnan(s.std_m[2])
    assert "std [mm]" in s.format_table()
    auto = depth_noise_stats(clean, noisy, bins=1)  # one bin over the clean range [1, 2]
    np.testing.assert_array_equal(auto.count, [6])


# --------------------------------------------------------------------------------------
# photometric noise
# --------------------------------------------------------------------------------------
def test_photometric_read_noise_std_matches_config():
    grey = np.full((200, 200, 3), 128, np.uint8)
    out = apply_photometric_noise(grey, np.random.default_rng(0), PhotometricNoiseConfig.off(read_noise_sigma=5.0))
    assert out.dtype == np.uint8 and out.shape == grey.shape
    error = out.astype(float) - 128
    assert abs(error.std() / math.sqrt(25 + 1 / 12) - 1) < 0.03  # rounding adds 1/12
    assert abs(error.mean()) < 0.1


def test_photometric_shot_noise_is_signal_dependent():
    image = np.zeros((200, 200, 3), np.uint8)
    image[:100] = 50
    image[100:] = 200
    out = apply_photometric_noise(image, np.random.default_rng(0), PhotometricNoiseConfig.off(shot_noise_gain=0.5))
    dark, bright = (out[:100].astype(float) - 50).std(), (out[100:].astype(float) - 200).std()
    assert abs(dark / 5.0 - 1) < 0.05 and abs(bright / 10.0 - 1) < 0.05  # sqrt(0.5 I)


def test_photometric_channel_gain_blur_and_jpeg():
    grey = np.full((32, 32, 3), 128, np.uint8)
    out = apply_photometric_noise(grey, np.random.default_rng(1), PhotometricNoiseConfig.off(channel_gain_sigma=0.1))
    for c in range(3):  # one gain per channel, the same for every pixel
        assert np.unique(out[..., c]).size == 1
    assert np.unique(out[0, 0]).size > 1

    dot = np.zeros((33, 33, 3), np.uint8)
    dot[16, 16] = 255
    blurred = apply_photometric_noise(dot, np.random.default_rng(0), PhotometricNoiseConfig.off(defocus_sigma_px=1.5))
    assert blurred[16, 16, 0] < 60 and blurred[16, 19, 0] > 0 and abs(int(blurred[..., 0].sum()) - 255) < 25
    streak = apply_photometric_noise(dot, np.random.default_rng(0), PhotometricNoiseConfig.off(motion_blur_px=9))
    lit = np.argwhere(streak[..., 0] > 0)
    extent = np.ptp(lit, axis=0).max()
    assert 6 <= extent <= 10 and abs(int(streak[..., 0].sum()) - 255) < 25

    checker = ((np.indices((64, 64)).sum(0) // 4) % 2 * 200 + 20).astype(np.uint8)[..., None].repeat(3, -1)
    jpeg = apply_photometric_noise(checker, np.random.default_rng(0), PhotometricNoiseConfig.off(jpeg_quality=30))
    error = np.abs(jpeg.astype(int) - checker)
    assert error.max() > 5 and error.mean() < 20
    same = apply_photometric_noise(checker, np.random.default_rng(0), PhotometricNoiseConfig.off())
    np.testing.assert_array_equal(same, checker)


def test_photometric_exposure_white_balance_and_vignetting():
    grey = np.full((41, 61, 3), 100, np.uint8)
    # exposure: the whole image scaled by one factor 2^e, |e| <= 1 stop, another per draw
    factors = []
    for seed in range(6):
        out = apply_photometric_noise(grey, np.random.default_rng(seed), PhotometricNoiseConfig.off(exposure_ev=1.0))
        assert np.unique(out).size == 1
        factors.append(out[0, 0, 0] / 100.0)
    assert 0.49 <= min(factors) and max(factors) <= 2.01 and max(factors) - min(factors) > 0.2
    # white balance: red up by t where blue goes down by t, green kept
    out = apply_photometric_noise(grey, np.random.default_rng(2), PhotometricNoiseConfig.off(white_balance_shift=0.2))
    r, g, b = (int(out[0, 0, c]) for c in range(3))
    assert g == 100 and r != 100 and abs((r - 100) + (b - 100)) <= 1 and abs(r - 100) <= 20
    # vignetting: the centre kept, the corners darker by the fraction, no draw made
    rng = np.random.default_rng(0)
    out = apply_photometric_noise(grey, rng, PhotometricNoiseConfig.off(vignetting=0.4))
    assert out[20, 30, 0] == 100 and out[0, 0, 0] == 60 and out[40, 60, 1] == 60
    assert 60 < out[0, 30, 0] < 100  # an edge's middle lies between
    assert rng.random() == np.random.default_rng(0).random()
    for name, value in (("exposure_ev", -1.0), ("white_balance_shift", 1.0), ("vignetting", -0.1)):
        with pytest.raises(ValueError, match=f"PhotometricNoiseConfig.{name}"):
            PhotometricNoiseConfig(**{name: value})


# --------------------------------------------------------------------------------------
# errors
# --------------------------------------------------------------------------------------
def test_depth_input_errors():
    K = _K(8, 8)
    rng = np.random.default_rng(0)
    with pytest.raises(TypeError, match="float32 metres, got uint16"):
        apply_depth_noise(np.full((8, 8), 1000, np.uint16), K, rng)
    with pytest.raises(ValueError, match="millimetres"):
        apply_depth_noise(np.full((8, 8), 1000.0, np.float32), K, rng)
    with pytest.raises(ValueError, match="3x3"):
        apply_depth_noise(np.ones((8, 8), np.float32), np.eye(2), rng)
    with pytest.raises(ValueError, match="focal"):
        apply_depth_noise(np.ones((8, 8), np.float32), np.diag([-1.0, 1.0, 1.0]), rng)
    with pytest.raises(TypeError, match="rng must be a numpy.random.Generator"):
        apply_depth_noise(np.ones((8, 8), np.float32), K, 0)
    with pytest.raises(TypeError, match="config must be a SensorNoiseConfig"):
        apply_depth_noise(np.ones((8, 8), np.float32), K, rng, PhotometricNoiseConfig())
    with pytest.raises(ValueError, match=r"normals must have shape \(8, 8, 3\)"):
        apply_depth_noise(np.ones((8, 8), np.float32), K, rng, normals=np.zeros((8, 8)))
    with pytest.raises(ValueError, match="noisy_m must have the shape"):
        depth_noise_stats(np.ones((8, 8), np.float32), np.ones((4, 8), np.float32))
    with pytest.raises(TypeError, match="rgb must be uint8"):
        apply_photometric_noise(np.zeros((8, 8, 3), np.float32), rng)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("axial_a_m", -0.001, "axial_a_m must be a finite number >= 0"),
        ("lateral_sigma_px", -1.0, "lateral_sigma_px must be a finite number >= 0"),
        ("edge_dropout_prob", 1.5, "edge_dropout_prob must be a probability in"),
        ("speckle_prob", -0.1, "speckle_prob must be a probability in"),
        ("grazing_angle_rad", 2.0, "grazing_angle_rad must be an angle"),
        ("hole_count", (3, 1), "hole_count must be two ints"),
        ("hole_radius_px", (0, 4), "hole_radius_px must be two numbers"),
        ("quantisation", "cm", "quantisation must be one of"),
        ("max_depth_m", 0.1, "max_depth_m must be a number > min_depth_m"),
        ("lateral_band_px", 1.5, "lateral_band_px must be an int"),
        ("flying_pixel_prob", 1.2, "flying_pixel_prob must be a probability in"),
        ("projector_offset_m", math.inf, "projector_offset_m must be a finite number"),
        ("depth_bias_m", "1mm", "depth_bias_m must be a finite number"),
        ("dark_threshold_dn", 0.0, "dark_threshold_dn must be a number in"),
    ],
)
def test_sensor_config_errors_name_the_field(field, value, message):
    with pytest.raises(ValueError, match=f"SensorNoiseConfig.{message}"):
        SensorNoiseConfig(**{field: value})


def test_photometric_config_errors_and_list_coercion():
    with pytest.raises(ValueError, match="PhotometricNoiseConfig.read_noise_sigma"):
        PhotometricNoiseConfig(read_noise_sigma=-1.0)
    with pytest.raises(ValueError, match="PhotometricNoiseConfig.jpeg_quality"):
        PhotometricNoiseConfig(jpeg_quality=0)
    cfg = SensorNoiseConfig(hole_count=[1, 2], hole_radius_px=[2, 3])  # as YAML gives them
    assert cfg.hole_count == (1, 2) and cfg.hole_radius_px == (2.0, 3.0)
    hash(cfg)
