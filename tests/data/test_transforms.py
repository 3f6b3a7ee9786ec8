import cv2
import numpy as np
import pytest
import trimesh

from uni6d.data.transforms import (
    AffineCrop,
    Compose,
    Resize,
    instance_crop,
    jitter_mask,
    photometric_noise,
    random_background_crop,
    random_crop_keep_all,
    random_depth_holes,
    random_multiscale,
    replace_background,
)
from uni6d.geometry.camera import project_points, transform_points
from uni6d.structures import Instance, RGBDFrame
from uni6d.synth.analytic import default_scene, render_scene

H, W = 240, 320
CYLINDER_LABELS = (3, 4)  # labels of the two cans in default_scene (objects[2], objects[3])


@pytest.fixture(scope="module")
def scene():
    """The analytic frame with the two cans as instances, plus their model points (model frame, m)."""
    spec = default_scene(H, W)
    r = render_scene(spec)
    instances, points = [], []
    for label in CYLINDER_LABELS:
        cyl = spec.objects[label - 1]
        R, t = cyl.pose()
        instances.append(Instance(obj_id=label, R_m2c=R, t_m2c=t, mask_visib=r.labels == label))
        mesh = trimesh.creation.cylinder(radius=cyl.radius, height=cyl.height)
        points.append(trimesh.sample.sample_surface(mesh, 3000, seed=label)[0])
    frame = RGBDFrame(rgb=r.rgb, depth_m=r.depth_m, K=r.K, instances=instances, frame_id="000000/000000")
    return frame, points


def _pixels(uv):
    return np.floor(uv + 0.5).astype(int)  # the pixel whose centre is nearest


def _mask_hit_fraction(frame, out, index, points_model, K_out):
    """Of the model points that project onto the instance mask in ``frame``: the fraction of those
    inside ``out`` that project (with ``K_out``, unchanged pose) onto its 3x3-dilated mask, how many
    are inside ``out``, and the fraction of all of them that hit the dilated mask."""
    inst = frame.instances[index]
    cam = transform_points(points_model, inst.R_m2c, inst.t_m2c)
    px = _pixels(project_points(cam, frame.K))
    inside = (px[:, 0] >= 0) & (px[:, 0] < frame.width) & (px[:, 1] >= 0) & (px[:, 1] < frame.height)
    on = np.zeros(len(px), bool)
    on[inside] = inst.mask_visib[px[inside, 1], px[inside, 0]]
    px2 = _pixels(project_points(cam[on], K_out))
    in_out = (px2[:, 0] >= 0) & (px2[:, 0] < out.width) & (px2[:, 1] >= 0) & (px2[:, 1] < out.height)
    dilated = cv2.dilate(out.instances[index].mask_visib.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    hits = dilated[px2[in_out, 1], px2[in_out, 0]]
    return (hits.mean() if hits.size else 0.0), int(in_out.sum()), hits.sum() / max(1, int(on.sum()))


def _transforms(frame):
    """Every geometric transform the projection test covers, with a name."""
    cases = [
        ("resize_up", Resize.by_scale((W, H), 1.7)),
        ("resize_down", Resize.by_scale((W, H), 0.55)),
        ("fractional_affine_crop", AffineCrop((40.3, 30.7, 250.9, 200.2), (150, 121))),
    ]
    for seed in range(3):
        cases.append((f"keep_all_{seed}", random_crop_keep_all(frame, np.random.default_rng(seed), p=1.0)))
    for index in range(2):
        for seed in range(3):
            cases.append((f"instance{index}_{seed}", instance_crop(frame, index, np.random.default_rng(seed))))
        cases.append((f"instance{index}_test", instance_crop(frame, index, short_side=224)))
    # step 1: keep-all crop, then multi-scale, as one warp
    rng = np.random.default_rng(7)
    crop = random_crop_keep_all(frame, rng, p=1.0)
    cropped = crop.apply_frame(frame)
    cases.append(("step1_chain", Compose((crop, random_multiscale(cropped, rng)))))
    # step 2: multi-scale, then an instance crop drawn on the resized frame
    scale = Resize.by_scale((W, H), 1.3)
    cases.append(("step2_chain", Compose((scale, instance_crop(scale.apply_frame(frame), 1, rng)))))
    return cases


# ------------------------------------------------------------------ the projection test
def test_projection_lands_on_transformed_mask(scene):
    frame, points = scene
    for name, transform in _transforms(frame):
        out = transform.apply_frame(frame)
        for index in range(2):
            np.testing.assert_array_equal(out.instances[index].R_m2c, frame.instances[index].R_m2c)
            np.testing.assert_array_equal(out.instances[index].t_m2c, frame.instances[index].t_m2c)
            frac, count, _ = _mask_hit_fraction(frame, out, index, points[index], out.K)
            if name.startswith(f"instance{index}"):
                assert count > 1000, (name, index, count)  # the cropped object is whole
            if count < 50:
                continue  # the other object may be cut out of an instance crop
            assert frac >= 0.95, (name, index, frac)
            # controls, so the test can fail: K shifted by a quarter of the object's width misses
            # the mask; for a resize, the un-updated K misses it too
            box = out.instances[index].box
            shifted = out.K.copy()
            shifted[0, 2] += (box[2] - box[0]) / 4
            _, _, wrong = _mask_hit_fraction(frame, out, index, points[index], shifted)
            assert wrong < 0.9, (name, index, wrong)
            if name.startswith("resize"):
                _, _, wrong = _mask_hit_fraction(frame, out, index, points[index], frame.K)
                assert wrong < 0.5, (name, index, wrong)


def test_projection_fixture_is_consistent(scene):
    # the identity must give ~all points on the mask (else the pose / mask pairing is wrong)
    frame, points = scene
    out = AffineCrop.identity((W, H)).apply_frame(frame)
    for index in range(2):
        frac, count, _ = _mask_hit_fraction(frame, out, index, points[index], out.K)
        assert frac == 1.0 and count > 2000


# ------------------------------------------------------------------ K by hand
def test_intrinsics_hand_values():
    K = np.array([[300.0, 0.0, 160.0], [0.0, 310.0, 120.0], [0.0, 0.0, 1.0]])
    crop = AffineCrop.crop((10, 20, 110, 220))
    assert crop.out_size == (100, 200)
    np.testing.assert_allclose(crop.apply_intrinsics(K), [[300, 0, 160 - 10], [0, 310, 120 - 20], [0, 0, 1]])
    up = Resize((W, H), (2 * W, 2 * H))
    np.testing.assert_allclose(
        up.apply_intrinsics(K), [[600, 0, 2 * (160 + 0.5) - 0.5], [0, 620, 2 * (120 + 0.5) - 0.5], [0, 0, 1]]
    )
    both = Compose((crop, Resize((100, 200), (200, 400))))
    np.testing.assert_allclose(
        both.apply_intrinsics(K), [[600, 0, 2 * (150 + 0.5) - 0.5], [0, 620, 2 * (100 + 0.5) - 0.5], [0, 0, 1]]
    )
    # crop + resize in one affine: box (10, 20)-(110, 220) to (50, 100) halves after the shift
    half = AffineCrop((10, 20, 110, 220), (50, 100))
    np.testing.assert_allclose(half.apply_intrinsics(K)[0], [150, 0, (160 - 10 + 0.5) * 0.5 - 0.5])
    # the pixel of a projected point moves exactly as K does
    X = np.array([[0.05, -0.02, 0.7], [-0.1, 0.08, 1.3]])
    for t in (crop, up, both, half):
        moved = t.apply_points(project_points(X, K))
        np.testing.assert_allclose(project_points(X, t.apply_intrinsics(K)), moved, atol=1e-9)


def test_box_of_mask_moves_with_the_pixels():
    mask = np.zeros((H, W), bool)
    mask[30:50, 10:20] = True  # pixel columns 10..19 -> box (10, 30, 20, 50)
    box = np.array([10, 30, 20, 50.0])
    for t in (Resize((W, H), (2 * W, 2 * H)), AffineCrop.crop((5, 25, 105, 125)), AffineCrop((0, 0, 160, 120), (W, H))):
        warped_box = Instance(1, np.eye(3), np.zeros(3), mask_visib=t.apply_mask(mask)).box
        np.testing.assert_allclose(t.apply_box(box), warped_box, atol=1e-9)
    # the box comes from the warped mask, not from the (here stale) input box
    stale = Instance(1, np.eye(3), np.zeros(3), mask_visib=mask, box=np.array([0, 0, 5, 5.0]))
    f = RGBDFrame(np.zeros((H, W, 3), np.uint8), np.zeros((H, W), np.float32), np.eye(3), [stale])
    np.testing.assert_allclose(Resize((W, H), (2 * W, 2 * H)).apply_frame(f).instances[0].box, [20, 60, 40, 100])
    # x2: columns 10..19 -> 20..39
    np.testing.assert_allclose(Resize((W, H), (2 * W, 2 * H)).apply_box(box), [20, 60, 40, 100])
    # a box cut by the crop is clipped; a box cut away is empty
    np.testing.assert_allclose(AffineCrop.crop((15, 0, 100, 100)).apply_box(box), [0, 30, 5, 50])
    np.testing.assert_array_equal(AffineCrop.crop((100, 0, 200, 100)).apply_box(box), np.zeros(4))


def test_frame_without_masks_transforms_boxes(scene):
    frame, _ = scene
    inst = Instance(1, np.eye(3), np.zeros(3), box=np.array([10, 30, 20, 50.0]))
    boxed = RGBDFrame(frame.rgb, frame.depth_m, frame.K, [inst])
    out = Resize((W, H), (W // 2, H // 2)).apply_frame(boxed)
    np.testing.assert_allclose(out.instances[0].box, [5, 15, 10, 25])
    assert out.instances[0].mask_visib is None and out.instances[0].mask_full is None


# ------------------------------------------------------------------ interpolation
def test_depth_is_never_interpolated_but_rgb_is(scene):
    frame, _ = scene
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.3, 2.0, (H, W)).astype(np.float32)
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[:, W // 2 :] = 255  # one vertical edge
    f = RGBDFrame(rgb, depth, frame.K, list(frame.instances))
    values = set(depth.ravel().tolist()) | {0.0}
    transforms = (
        Resize.by_scale((W, H), 1.7),
        Resize.by_scale((W, H), 0.45),
        AffineCrop((40.3, 30.7, 250.9, 200.2), (170, 111)),
        instance_crop(f, 0, np.random.default_rng(3)),
    )
    for t in transforms:
        out = t.apply_frame(f)
        assert set(out.depth_m.ravel().tolist()) <= values
        assert out.depth_m.dtype == np.float32
    up = Resize.by_scale((W, H), 1.7).apply_frame(f)
    assert ((up.rgb > 0) & (up.rgb < 255)).any()  # linear blends the edge
    assert (up.depth_m > 0).all()  # an in-image resize has no border zeros


def test_apply_frame_leaves_the_input_untouched(scene):
    frame, _ = scene
    inst = frame.instances[0]
    before = (frame.rgb.copy(), frame.depth_m.copy(), frame.K.copy(), inst.mask_visib.copy(), inst.box.copy())
    out = instance_crop(frame, 0, np.random.default_rng(0)).apply_frame(frame)
    out.rgb[:] = 0
    out.depth_m[:] = 0
    out.K[0, 0] = 1
    out.instances[0].R_m2c[:] = 0
    after = (frame.rgb, frame.depth_m, frame.K, frame.instances[0].mask_visib, frame.instances[0].box)
    for a, b in zip(before, after):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(frame.instances[0].R_m2c, default_scene(H, W).objects[2].pose()[0])
    assert out.frame_id == frame.frame_id


# ------------------------------------------------------------------ composition
def test_compose_equals_applying_in_turn(scene):
    frame, _ = scene
    crop, up = AffineCrop.crop((30, 20, 230, 170)), Resize((200, 150), (400, 300))
    one = Compose((crop, up)).apply_frame(frame)
    two = up.apply_frame(crop.apply_frame(frame))
    np.testing.assert_array_equal(one.depth_m, two.depth_m)
    np.testing.assert_allclose(one.K, two.K)
    for a, b in zip(one.instances, two.instances):
        np.testing.assert_array_equal(a.mask_visib, b.mask_visib)
        np.testing.assert_array_equal(a.box, b.box)
    # a second crop reaching past the first one sees zeros, as in turn (not the original pixels)
    inner, outer = AffineCrop.crop((100, 80, 200, 160)), AffineCrop.crop((-20, -10, 130, 100))
    one = Compose((inner, outer)).apply_frame(frame)
    two = outer.apply_frame(inner.apply_frame(frame))
    np.testing.assert_array_equal(one.depth_m, two.depth_m)
    np.testing.assert_array_equal(one.rgb, two.rgb)
    # output (150 x 110): the inner crop (100 x 80) lands on columns 20..119, rows 10..89
    content = np.zeros((110, 150), bool)
    content[10:90, 20:120] = True
    assert (one.depth_m[~content] == 0).all() and (one.depth_m[content] > 0).all()
    assert one.instances[1].box[2] <= 120
    # nesting flattens
    up2 = Resize((150, 110), (300, 220))
    assert Compose((Compose((inner, outer)), up2)).transforms == (inner, outer, up2)


# ------------------------------------------------------------------ policies
def test_instance_crop_keeps_the_object_whole_and_sizes(scene):
    frame, _ = scene
    for index in range(2):
        box = frame.instances[index].box
        for seed in range(8):
            t = instance_crop(frame, index, np.random.default_rng(seed))
            width, height = t.out_size
            assert min(width, height) in (180, 200, 224, 250, 270) or max(width, height) == 360
            assert max(width, height) <= 360
            mapped = t.apply_box(box)
            # the box fills 1 / 1.3 of the crop along each axis (output rounded up by < 1 px)
            np.testing.assert_allclose((mapped[2] - mapped[0]) / width, 1 / 1.3, rtol=0.01)
            np.testing.assert_allclose((mapped[3] - mapped[1]) / height, 1 / 1.3, rtol=0.01)
            out = t.apply_frame(frame)
            mask_box = out.instances[index].box
            assert mask_box[0] >= 0 and mask_box[1] >= 0 and mask_box[2] <= width and mask_box[3] <= height
            # nothing of the object is cut: its pixel count scales with the area
            area_ratio = out.instances[index].mask_visib.sum() / frame.instances[index].mask_visib.sum()
            scale = width / (t.box[2] - t.box[0])
            np.testing.assert_allclose(area_ratio, scale**2, rtol=0.05)
            # isotropic scale
            np.testing.assert_allclose(t.matrix[0, 0], t.matrix[1, 1], rtol=1e-9)
        # test time: centred, short side 224 unless the long side 360 caps it (a tall can)
        t = instance_crop(frame, index, short_side=224)
        w, h = 1.3 * (box[2] - box[0]), 1.3 * (box[3] - box[1])
        s = min(224 / min(w, h), 360 / max(w, h))
        assert t.out_size == (int(np.ceil(w * s - 1e-6)), int(np.ceil(h * s - 1e-6)))
        assert min(t.out_size) == 224 or max(t.out_size) == 360
        mapped = t.apply_box(box)
        np.testing.assert_allclose((mapped[0] + mapped[2]) / 2, t.out_size[0] / 2, atol=1e-6)
        np.testing.assert_allclose((mapped[1] + mapped[3]) / 2, t.out_size[1] / 2, atol=1e-6)


def test_instance_crop_long_side_cap_and_jitter_zero():
    rgb = np.zeros((H, W, 3), np.uint8)
    inst = Instance(1, np.eye(3), np.zeros(3), box=np.array([10.0, 100.0, 210.0, 120.0]))  # 200 x 20 px
    f = RGBDFrame(rgb, np.zeros((H, W), np.float32), np.eye(3), [inst])
    t = instance_crop(f, 0, np.random.default_rng(0), expand=0.0, jitter=0.0)
    assert t.out_size == (360, 36)  # long side capped: scale 360 / 200
    np.testing.assert_allclose(t.box, (10.0, 100.0, 210.0, 120.0), atol=1e-9)  # jitter 0, expand 0: the box


def test_keep_all_crop_keeps_every_box(scene):
    frame, _ = scene
    strict = 0
    for seed in range(10):
        t = random_crop_keep_all(frame, np.random.default_rng(seed), p=1.0)
        x0, y0, x1, y1 = t.box
        assert t.out_size == (x1 - x0, y1 - y0) and t.matrix[0, 0] == 1.0  # crop only
        assert 0 <= x0 and 0 <= y0 and x1 <= W and y1 <= H
        for inst in frame.instances:
            b = inst.box
            assert x0 <= b[0] and y0 <= b[1] and b[2] <= x1 and b[3] <= y1
            np.testing.assert_allclose(t.apply_box(b), b - [x0, y0, x0, y0])
        strict += t.out_size != (W, H)
    assert strict >= 8
    assert random_crop_keep_all(frame, np.random.default_rng(0), p=0.0) == AffineCrop.identity((W, H))
    cropped = sum(random_crop_keep_all(frame, np.random.default_rng(s), p=0.3).out_size != (W, H) for s in range(300))
    assert 60 <= cropped <= 120  # ~ 0.3 of 300


def test_keep_all_crop_draws_every_allowed_edge_and_no_other():
    # union box (2, 3)-(317.5, 236) in a 320 x 240 frame:
    # x0 in {0, 1, 2}, y0 in {0..3}, x1 in {318..320} (317.5 rounds out), y1 in {236..240}
    boxes = [np.array([2.0, 10.0, 100.0, 236.0]), np.array([50.0, 3.0, 317.5, 200.0])]
    instances = [Instance(i, np.eye(3), np.zeros(3), box=b) for i, b in enumerate(boxes)]
    f = RGBDFrame(np.zeros((H, W, 3), np.uint8), np.zeros((H, W), np.float32), np.eye(3), instances)
    edges = np.array([random_crop_keep_all(f, np.random.default_rng(s), p=1.0).box for s in range(200)])
    allowed = [{0, 1, 2}, {0, 1, 2, 3}, {318, 319, 320}, {236, 237, 238, 239, 240}]
    assert [set(edges[:, i].tolist()) for i in range(4)] == allowed
    # no instances: the identity
    empty = RGBDFrame(f.rgb, f.depth_m, f.K)
    assert random_crop_keep_all(empty, np.random.default_rng(0), p=1.0) == AffineCrop.identity((W, H))


def test_random_multiscale_hand_values():
    f = RGBDFrame(np.zeros((H, W, 3), np.uint8), np.zeros((H, W), np.float32), np.eye(3))
    sizes = {random_multiscale(f, np.random.default_rng(s)).out_size for s in range(60)}
    # short side 240 -> s; long 320 * s / 240, and 720 is capped by the long side 900 (s = 900 / 320)
    assert sizes == {(427, 320), (533, 400), (640, 480), (800, 600), (900, 675)}
    t = random_multiscale(f, np.random.default_rng(0), short_sides=(120,), max_long=900)
    assert t == Resize((W, H), (160, 120))


def test_determinism(scene):
    frame, _ = scene

    def draw(seed):
        rng = np.random.default_rng(seed)
        crop = random_crop_keep_all(frame, rng, p=1.0)
        t = Compose((crop, random_multiscale(crop.apply_frame(frame), rng)))
        return (
            t,
            instance_crop(frame, 1, rng),
            photometric_noise(frame.rgb, rng),
            jitter_mask(frame.instances[0].mask_visib, rng, p=1.0),
            random_depth_holes(frame.depth_m, rng),
        )

    a, b, c = draw(5), draw(5), draw(6)
    assert a[0] == b[0] and a[1] == b[1]
    for x, y in zip(a[2:], b[2:]):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a[1].apply_frame(frame).rgb, b[1].apply_frame(frame).rgb)
    assert a[1] != c[1] and not np.array_equal(a[2], c[2]) and not np.array_equal(a[4], c[4])


# ------------------------------------------------------------------ background
def _background(h=100, w=150, seed=1):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (h, w, 3), dtype=np.uint8), rng.uniform(0.5, 3.0, (h, w)).astype(np.float32)


def test_replace_background_outside_masks(scene):
    frame, _ = scene
    bg_rgb, bg_depth = _background()
    out = replace_background(frame, bg_rgb, np.random.default_rng(3), background_depth_m=bg_depth)
    crop = random_background_crop((150, 100), (W, H), np.random.default_rng(3))
    fg = frame.instances[0].mask_visib | frame.instances[1].mask_visib
    np.testing.assert_array_equal(out.rgb[fg], frame.rgb[fg])
    np.testing.assert_array_equal(out.depth_m[fg], frame.depth_m[fg])
    np.testing.assert_array_equal(out.rgb[~fg], crop.apply_image(bg_rgb)[~fg])
    np.testing.assert_array_equal(out.depth_m[~fg], crop.apply_depth(bg_depth)[~fg])
    assert not np.array_equal(out.rgb[~fg], frame.rgb[~fg])
    np.testing.assert_array_equal(out.K, frame.K)
    # same-size background, min_scale 1: the crop is the whole background, pasted as is
    same_rgb, _ = _background(H, W, seed=2)
    out = replace_background(frame, same_rgb, np.random.default_rng(0), min_scale=1.0)
    np.testing.assert_array_equal(out.rgb[~fg], same_rgb[~fg])
    np.testing.assert_array_equal(out.depth_m, frame.depth_m)  # no background depth: kept


def test_replace_background_missing_depth(scene):
    frame, _ = scene
    depth = frame.depth_m.copy()
    depth[:, :40] = 0  # a render with nothing behind the left band
    f = RGBDFrame(frame.rgb, depth, frame.K, list(frame.instances))
    bg_rgb, bg_depth = _background(H, W, seed=4)
    rng = np.random.default_rng(0)
    out = replace_background(f, bg_rgb, rng, background_depth_m=bg_depth, region="missing_depth", min_scale=1.0)
    np.testing.assert_array_equal(out.rgb[:, :40], bg_rgb[:, :40])
    np.testing.assert_array_equal(out.depth_m[:, :40], bg_depth[:, :40])
    np.testing.assert_array_equal(out.rgb[:, 40:], frame.rgb[:, 40:])
    np.testing.assert_array_equal(out.depth_m[:, 40:], depth[:, 40:])


def test_random_background_crop_has_the_frame_aspect():
    for seed in range(5):
        t = random_background_crop((400, 100), (W, H), np.random.default_rng(seed))
        x0, y0, x1, y1 = t.box
        np.testing.assert_allclose((x1 - x0) / (y1 - y0), W / H)
        assert x0 >= 0 and y0 >= 0 and x1 <= 400 + 1e-9 and y1 <= 100 + 1e-9 and (y1 - y0) >= 50 - 1e-9


# ------------------------------------------------------------------ mask jitter
def test_jitter_mask_is_a_dilation_or_erosion():
    mask = np.zeros((60, 80), bool)
    mask[20:40, 25:50] = True
    candidates = {}
    for k in (3, 5, 7):
        kernel = np.ones((k, k), np.uint8)
        candidates[("dilate", k)] = cv2.dilate(mask.astype(np.uint8), kernel).astype(bool)
        candidates[("erode", k)] = cv2.erode(mask.astype(np.uint8), kernel).astype(bool)
    # by hand: a k x k square grows / shrinks the 20 x 25 rectangle by (k - 1) / 2 per side
    assert candidates[("dilate", 5)].sum() == 24 * 29 and candidates[("erode", 7)].sum() == 14 * 19
    seen = set()
    for seed in range(60):
        out = jitter_mask(mask, np.random.default_rng(seed), p=1.0)
        match = [key for key, c in candidates.items() if np.array_equal(out, c)]
        assert len(match) == 1
        seen.add(match[0])
    assert seen == set(candidates)
    for seed in range(5):
        np.testing.assert_array_equal(jitter_mask(mask, np.random.default_rng(seed), p=0.0), mask)
    changed = sum(not np.array_equal(jitter_mask(mask, np.random.default_rng(s)), mask) for s in range(200))
    assert 130 <= changed <= 170  # p = 0.75
    one = jitter_mask(mask, np.random.default_rng(0), p=1.0, kernels=(3,))
    assert one.sum() in (22 * 27, 18 * 23)


# ------------------------------------------------------------------ depth holes
def test_random_depth_holes_only_removes_depth(scene):
    frame, _ = scene
    out = random_depth_holes(frame.depth_m, np.random.default_rng(0), max_blobs=6, speckle=0.01)
    kept = out > 0
    np.testing.assert_array_equal(out[kept], frame.depth_m[kept])
    assert (~kept).sum() > (frame.depth_m == 0).sum() + 0.005 * H * W
    none = random_depth_holes(frame.depth_m, np.random.default_rng(0), max_blobs=0, speckle=0.0)
    np.testing.assert_array_equal(none, frame.depth_m)
    half = random_depth_holes(frame.depth_m, np.random.default_rng(1), max_blobs=0, speckle=0.5)
    assert 0.45 < (half == 0).mean() < 0.55
    # 0 or 1 ellipse of semi-axes 0.2 W = 64, 0.2 H = 48 px, centred in the image (may be cut by the border)
    area = np.pi * 64 * 48
    counts = [
        int(
            (
                random_depth_holes(
                    np.ones((H, W), np.float32),
                    np.random.default_rng(s),
                    max_blobs=1,
                    blob_radius=(0.2, 0.2),
                    speckle=0.0,
                )
                == 0
            ).sum()
        )
        for s in range(12)
    ]
    assert 0 in counts and max(counts) > 0.7 * area and max(counts) < 1.1 * area


# ------------------------------------------------------------------ photometric
def test_photometric_noise():
    rng = np.random.default_rng(0)
    rgb = rng.integers(40, 216, (H // 2, W // 2, 3), dtype=np.uint8)
    out = photometric_noise(rgb, np.random.default_rng(1))
    assert out.dtype == np.uint8 and out.shape == rgb.shape and not np.array_equal(out, rgb)
    off = dict(hue=0.0, saturation=0.0, value=0.0, blur_p=0.0, noise_std=0.0)
    same = photometric_noise(rgb, np.random.default_rng(1), **off)
    np.testing.assert_array_equal(same, rgb)
    assert same is not rgb
    # noise only: residual std ~ noise_std
    noisy = photometric_noise(rgb, np.random.default_rng(2), **{**off, "noise_std": 5.0})
    assert 4.5 < (noisy.astype(float) - rgb).std() < 5.5
    # value only: every channel scaled by one factor in [0.8, 1.2]
    bright = photometric_noise(rgb, np.random.default_rng(3), **{**off, "value": 0.2}).astype(float)
    ratio = bright / rgb
    assert 0.8 <= ratio.mean() <= 1.2 and np.abs(ratio - ratio.mean()).max() < 0.02
    # saturation only: brightness (max channel) kept; hue only: max and min channel kept
    sat = photometric_noise(rgb, np.random.default_rng(5), **{**off, "saturation": 0.5}).astype(int)
    assert np.abs(sat.max(-1) - rgb.max(-1)).max() <= 1 and np.abs(sat.min(-1) - rgb.min(-1)).max() > 5
    hue = photometric_noise(rgb, np.random.default_rng(6), **{**off, "hue": 0.2}).astype(int)
    assert np.abs(hue.max(-1) - rgb.max(-1)).max() <= 1 and np.abs(hue.min(-1) - rgb.min(-1)).max() <= 1
    assert np.abs(hue - rgb).max() > 5
    # blur only, fixed sigma: equals OpenCV's Gaussian blur
    blurred = photometric_noise(rgb, np.random.default_rng(4), **{**off, "blur_p": 1.0}, blur_sigma=(1.0, 1.0))
    expected = cv2.GaussianBlur(rgb.astype(np.float32) / 255, (0, 0), 1.0) * 255
    assert np.abs(blurred - expected).max() <= 0.5 + 1e-3


# ------------------------------------------------------------------ errors
def test_error_paths(scene):
    frame, _ = scene
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="box"):
        AffineCrop((10, 0, 5, 10), (4, 4))
    with pytest.raises(ValueError, match="out_size"):
        AffineCrop((0, 0, 5, 10), (0, 4))
    with pytest.raises(ValueError, match="in_size"):
        Resize((W, 1.5), (10, 10))
    with pytest.raises(ValueError, match="scale"):
        Resize.by_scale((W, H), -1.0)
    with pytest.raises(ValueError, match="instance_index"):
        instance_crop(frame, 2, rng)
    with pytest.raises(ValueError, match="short_side"):
        instance_crop(frame, 0)  # several sizes, no rng
    with pytest.raises(ValueError, match="expand"):
        instance_crop(frame, 0, rng, expand=-0.1)
    no_pixels = Instance(1, np.eye(3), np.zeros(3), mask_visib=np.zeros((H, W), bool))
    empty = RGBDFrame(frame.rgb, frame.depth_m, frame.K, [no_pixels])
    with pytest.raises(ValueError, match="non-empty box"):
        instance_crop(empty, 0, rng)
    with pytest.raises(ValueError, match="p must lie in"):
        random_crop_keep_all(frame, rng, p=1.5)
    with pytest.raises(ValueError, match="p must lie in"):
        jitter_mask(frame.instances[0].mask_visib, rng, p=-0.1)
    with pytest.raises(ValueError, match="odd"):
        jitter_mask(frame.instances[0].mask_visib, rng, kernels=(4,))
    with pytest.raises(TypeError, match="rng"):
        random_multiscale(frame, 0)
    with pytest.raises(TypeError, match="background_rgb must be uint8"):
        replace_background(frame, np.zeros((10, 10, 3), np.float32), rng)
    with pytest.raises(ValueError, match="background_depth_m"):
        replace_background(frame, np.zeros((10, 10, 3), np.uint8), rng, background_depth_m=np.zeros((5, 5), np.float32))
    with pytest.raises(ValueError, match="region"):
        replace_background(frame, np.zeros((10, 10, 3), np.uint8), rng, region="sky")
    boxed = Instance(1, np.eye(3), np.zeros(3), box=np.array([0, 0, 5, 5.0]))
    no_mask = RGBDFrame(frame.rgb, frame.depth_m, frame.K, [boxed])
    with pytest.raises(ValueError, match="mask_visib"):
        replace_background(no_mask, np.zeros((10, 10, 3), np.uint8), rng)
    with pytest.raises(TypeError, match="rgb must be uint8"):
        photometric_noise(frame.rgb.astype(np.float32), rng)
    with pytest.raises(ValueError, match="hue"):
        photometric_noise(frame.rgb, rng, hue=0.7)
    with pytest.raises(TypeError, match="depth_m must be float32"):
        random_depth_holes(frame.depth_m.astype(np.uint16), rng)
    with pytest.raises(TypeError, match="RGBDFrame"):
        Resize((W, H), (10, 10)).apply_frame(frame.rgb)
    with pytest.raises(TypeError, match="GeometricTransform"):
        Compose((Resize((W, H), (10, 10)), "flip"))
    with pytest.raises(ValueError, match="in_size"):
        Compose((AffineCrop.crop((0, 0, 100, 100)), Resize((W, H), (10, 10))))
