import dataclasses

import numpy as np
import pytest
import torch

from uni6d.data.instance_inputs import (
    LINEMOD_CROP_CONFIG,
    InstanceBatch,
    InstanceCropConfig,
    build_instance_batch,
    build_target_batch,
    concat_instance_batches,
    warp_input_stack,
)
from uni6d.data.seg_dataset import warped_uv_map
from uni6d.data.targets import InstanceTargets
from uni6d.data.transforms import STEP2_SHORT_SIDES, AffineCrop
from uni6d.geometry import InputSpec, InputStack, build_input_stack
from uni6d.models3d import ObjectModel
from uni6d.structures import Detections, Instance, RGBDFrame, box_from_mask
from uni6d.synth.analytic import Cylinder, default_scene, render_scene

H, W = 120, 160
# default_scene: labels 1, 2 spheres, 3, 4 cans; obj 10 (eggbox) keeps PE unmasked on LineMOD
OBJ_OF_LABEL = {1: 1, 2: 2, 3: 10, 4: 5}
SPEC = InputSpec(depth_divisor=2.0)
MASKED = ("r", "g", "b", "d", "u", "v", "x", "y", "nx", "ny", "nz")


@pytest.fixture(scope="module")
def scene():
    """The analytic frame (exact depth), its input stack, targets and box models of the 4 objects."""
    spec = default_scene(H, W)
    r = render_scene(spec)
    stack = build_input_stack(r.rgb, r.depth_m, r.K, SPEC)
    xyz = np.concatenate([stack.group("xy"), r.depth_m[None]]).astype(np.float32)
    instances, targets, models = [], [], {}
    for label, obj_id in OBJ_OF_LABEL.items():
        obj = spec.objects[label - 1]
        if isinstance(obj, Cylinder):
            R, t = obj.pose()
            half = np.array([obj.radius, obj.radius, obj.height / 2])
        else:
            R, t = np.eye(3), np.asarray(obj.centre)
            half = np.full(3, obj.radius)
        mask = r.labels == label
        instances.append(Instance(obj_id=obj_id, R_m2c=R, t_m2c=t, mask_visib=mask, gt_id=label - 1))
        abc = np.einsum("ji,jhw->ihw", R, xyz - t[:, None, None]) * mask
        targets.append(
            InstanceTargets(
                obj_id=obj_id,
                gt_id=label - 1,
                mask_visib=mask,
                mask_full=mask,
                depth_m=np.where(mask, r.depth_m, 0).astype(np.float32),
                xyz=(xyz * mask).astype(np.float32),
                normals=(r.normals.transpose(2, 0, 1) * mask).astype(np.float32),
                abc=abc.astype(np.float32),
            )
        )
        corners = np.array([-half, half])
        models[obj_id] = ObjectModel(
            obj_id=obj_id,
            name=f"obj_{obj_id}",
            vertices=corners,
            faces=None,
            points=corners,
            diameter=float(2 * np.linalg.norm(half)),
            bbox_min=-half,
            bbox_size=2 * half,
        )
    frame = RGBDFrame(rgb=r.rgb, depth_m=r.depth_m, K=r.K, instances=instances, frame_id="000000/000000")
    return frame, stack, targets, models


def source_pixels(transform: AffineCrop, out_hw) -> tuple[np.ndarray, np.ndarray]:
    """Continuous original pixel (u, v) that each crop column / row shows: A^-1 p'."""
    A = transform.matrix
    return (np.arange(out_hw[1]) - A[0, 2]) / A[0, 0], (np.arange(out_hw[0]) - A[1, 2]) / A[1, 1]


def channel(batch: InstanceBatch, name: str) -> np.ndarray:
    return batch.inputs[:, batch.channels.index(name)].numpy()


def test_uv_carries_the_original_pixel_coordinates(scene):
    frame, stack, _, _ = scene
    batch = build_instance_batch(stack, frame, rng=np.random.default_rng(0), train=True)
    assert len(batch) == 4
    h, w = batch.inputs.shape[2:]
    for b, transform in enumerate(batch.transforms):
        u_src, v_src = source_pixels(transform, (h, w))
        mask = batch.masks_crop[b].numpy()
        assert mask.sum() > 50
        expect_u = np.broadcast_to(u_src[None, :] / W, (h, w))
        expect_v = np.broadcast_to(v_src[:, None] / H, (h, w))
        assert np.abs(channel(batch, "u")[b][mask] - expect_u[mask]).max() <= 1 / (2 * W)
        assert np.abs(channel(batch, "v")[b][mask] - expect_v[mask]).max() <= 1 / (2 * H)
        # the same values as step 1's closed form, wherever there is content
        ref = warped_uv_map(transform, (W, H))
        assert np.allclose(channel(batch, "u")[b][mask], ref[0][mask], atol=1e-6)
        # PE is the encoding of that UV, not a blend of the full-resolution PE
        pe = channel(batch, "pe_sin2_u")[b][mask]
        assert np.allclose(pe, np.sin(4 * np.pi * ref[0][mask]), atol=1e-5)


def test_projection_stays_intact_through_the_crop(scene):
    frame, stack, _, _ = scene
    batch = build_instance_batch(stack, frame, rng=np.random.default_rng(1), train=True)
    b = 2  # the can of label 3 (obj 10)
    inst = frame.instances[b]
    assert int(batch.obj_ids[b]) == 10
    # a visible surface point of the can, in the model frame
    v0, u0 = np.argwhere(inst.mask_visib)[len(np.argwhere(inst.mask_visib)) // 2]
    p_cam = frame.depth_m[v0, u0] * np.linalg.inv(frame.K) @ np.array([u0, v0, 1.0])
    point_model = inst.R_m2c.T @ (p_cam - inst.t_m2c)
    x = inst.R_m2c @ point_model + inst.t_m2c
    uvw = frame.K @ x
    assert np.allclose(uvw[:2] / uvw[2], (u0, v0), atol=1e-9)
    uvw = batch.K_crop[b].double().numpy() @ x
    crop_px = uvw[:2] / uvw[2]
    assert np.allclose(crop_px, batch.transforms[b].apply_points(np.array([[u0, v0]]))[0], atol=1e-3)
    cu, cv = np.rint(crop_px).astype(int)
    assert batch.masks_crop[b, cv, cu]
    scale = batch.transforms[b].matrix[0, 0]
    assert scale > 3  # an upscale: many crop pixels per original pixel
    assert abs(channel(batch, "u")[b, cv, cu] - u0 / W) <= 0.5 / scale / W + 1e-6
    assert abs(channel(batch, "v")[b, cv, cu] - v0 / H) <= 0.5 / scale / H + 1e-6


def test_outside_the_mask_is_zero_inside_unchanged(scene):
    frame, stack, _, _ = scene
    masked = build_instance_batch(stack, frame, LINEMOD_CROP_CONFIG, np.random.default_rng(2), train=True)
    box_only = build_instance_batch(
        stack, frame, dataclasses.replace(LINEMOD_CROP_CONFIG, apply_mask=False), np.random.default_rng(2), train=True
    )
    assert torch.equal(masked.masks_crop, box_only.masks_crop)
    pe = [i for i, c in enumerate(masked.channels) if c.startswith("pe_")]
    plain = [masked.channels.index(c) for c in MASKED]
    for b in range(len(masked)):
        inside = masked.masks_crop[b]
        assert torch.equal(masked.inputs[b][:, inside], box_only.inputs[b][:, inside])
        assert (masked.inputs[b][plain][:, ~inside] == 0).all()
        outside_pe = masked.inputs[b][pe][:, ~inside]
        if int(masked.obj_ids[b]) == 10:  # eggbox: PE is not masked (LineMOD supplement)
            assert torch.equal(outside_pe, box_only.inputs[b][pe][:, ~inside])
            assert (outside_pe != 0).any()
        else:
            assert (outside_pe == 0).all()
        # box only: everything of the warped stack is kept
        whole = warp_input_stack(stack, box_only.transforms[b]).data
        assert np.array_equal(box_only.inputs[b].numpy(), whole)
        assert (box_only.inputs[b][plain][:, ~inside] != 0).any()


def test_depth_xy_normals_are_nearest_values(scene):
    frame, stack, _, _ = scene
    cfg = InstanceCropConfig(apply_mask=False)
    batch = build_instance_batch(stack, frame, cfg, np.random.default_rng(3), train=True)
    for name in ("d", "x", "y", "nx", "ny", "nz"):
        full = stack.data[stack.channels.index(name)]
        crop = channel(batch, name)
        assert np.isin(crop, np.append(full, 0)).all(), name
    rgb = channel(batch, "r")
    assert not np.isin(rgb, stack.data[0]).all()  # rgb is interpolated (a real blend exists)


def test_integer_crop_is_exact_and_no_crop_is_the_image(scene):
    frame, stack, _, _ = scene
    warped = warp_input_stack(stack, AffineCrop.crop((30, 20, 110, 90)))
    assert np.array_equal(warped.data, stack.data[:, 20:90, 30:110])
    full = build_instance_batch(stack, frame, InstanceCropConfig(crop=False))
    assert full.inputs.shape == (4, stack.data.shape[0], H, W)
    assert np.array_equal(full.inputs[0].numpy(), stack.data)
    assert torch.equal(full.boxes_crop, full.boxes_image)
    assert torch.allclose(full.K_crop[0].double(), torch.as_tensor(frame.K))


def test_boxes_crop_hold_the_mask_and_lie_in_the_crop(scene):
    frame, stack, _, _ = scene
    for seed in range(3):
        batch = build_instance_batch(stack, frame, rng=np.random.default_rng(seed), train=True)
        h, w = batch.inputs.shape[2:]
        for b in range(len(batch)):
            box = batch.boxes_crop[b].double().numpy()
            mask_box = box_from_mask(batch.masks_crop[b].numpy())
            assert (mask_box[:2] >= box[:2] - 1).all() and (mask_box[2:] <= box[2:] + 1).all()
            assert np.allclose(mask_box, box, atol=1.0 + batch.transforms[b].matrix[0, 0])
            assert box[0] >= 0 and box[1] >= 0 and box[2] <= w and box[3] <= h
            assert np.allclose(batch.transforms[b].apply_box(batch.boxes_image[b].double().numpy()), box, atol=1e-4)


def test_sizes_train_and_test(scene):
    frame, stack, _, _ = scene
    one = dataclasses.replace(frame, instances=frame.instances[2:3])
    drawn = set()
    for seed in range(8):
        batch = build_instance_batch(stack, one, rng=np.random.default_rng(seed), train=True)
        h, w = batch.inputs.shape[2:]
        # the short side is drawn from the set unless the long side would pass 360, which then rules
        assert max(h, w) <= 360 and (min(h, w) in STEP2_SHORT_SIDES or max(h, w) == 360)
        drawn.add((h, w))
        all_four = build_instance_batch(stack, frame, rng=np.random.default_rng(seed), train=True)
        assert max(all_four.inputs.shape[2:]) <= 360 and min(all_four.inputs.shape[2:]) >= min(STEP2_SHORT_SIDES)
        for t in all_four.transforms:  # widened, never stretched
            assert t.out_size == (all_four.inputs.shape[3], all_four.inputs.shape[2])
            assert np.isclose(t.matrix[0, 0], t.matrix[1, 1], rtol=1e-9)
    assert len(drawn) > 1
    sphere = dataclasses.replace(frame, instances=frame.instances[:1])  # near-square: 224 rules
    test = build_instance_batch(stack, sphere)
    assert min(test.inputs.shape[2:]) == 224 and max(test.inputs.shape[2:]) < 360
    assert min(build_instance_batch(stack, sphere, short_side=180).inputs.shape[2:]) == 180
    # test-time crop is centred on the box
    box = test.boxes_crop[0].numpy()
    h, w = test.inputs.shape[2:]
    assert np.allclose((box[0] + box[2]) / 2, w / 2, atol=0.5) and np.allclose((box[1] + box[3]) / 2, h / 2, atol=0.5)


def test_determinism_with_the_rng(scene):
    frame, stack, _, _ = scene
    a = build_instance_batch(stack, frame, rng=np.random.default_rng(7), train=True)
    b = build_instance_batch(stack, frame, rng=np.random.default_rng(7), train=True)
    c = build_instance_batch(stack, frame, rng=np.random.default_rng(8), train=True)
    assert torch.equal(a.inputs, b.inputs) and a.transforms == b.transforms
    assert torch.equal(a.masks_crop, b.masks_crop)
    assert a.transforms != c.transforms
    # test time does not depend on an rng at all
    t1, t2 = build_instance_batch(stack, frame), build_instance_batch(stack, frame, rng=np.random.default_rng(9))
    assert torch.equal(t1.inputs, t2.inputs)


def test_centroids_are_the_mean_masked_xyz(scene):
    frame, stack, _, _ = scene
    depth = frame.depth_m.copy()
    depth[frame.instances[0].mask_visib] = 0  # no valid depth for instance 0
    frame = dataclasses.replace(frame, depth_m=depth)
    batch = build_instance_batch(stack, frame)
    assert batch.centroid_valid.tolist() == [False, True, True, True]
    assert torch.equal(batch.centroids[0], torch.zeros(3))
    xy = stack.group("xy")
    for b in range(1, 4):
        m = frame.instances[b].mask_visib
        expect = [xy[0][m].mean(), xy[1][m].mean(), frame.depth_m[m].mean()]
        assert np.allclose(batch.centroids[b].numpy(), expect, atol=1e-6)


def test_detections_give_the_gt_test_batch(scene):
    frame, stack, _, _ = scene
    masks = np.stack([inst.mask_visib for inst in frame.instances])
    dets = Detections(
        obj_ids=[i.obj_id for i in frame.instances],
        scores=[0.9, 0.8, 0.7, 0.6],
        boxes=np.stack([i.box for i in frame.instances]),
        masks=masks,
    )
    from_dets = build_instance_batch(stack, dataclasses.replace(frame, instances=[]), detections=dets)
    from_gt = build_instance_batch(stack, frame)
    assert torch.equal(from_dets.inputs, from_gt.inputs)
    assert torch.allclose(from_dets.scores, torch.tensor([0.9, 0.8, 0.7, 0.6]))
    assert torch.equal(from_gt.scores, torch.ones(4))


def test_targets_at_28x28(scene):
    frame, stack, targets, models = scene
    batch = build_instance_batch(stack, frame, rng=np.random.default_rng(4), train=True)
    raw = build_target_batch(targets, batch)
    out = build_target_batch(targets, batch, models=models)
    assert out["mask"].shape == (4, 28, 28) and out["depth"].shape == (4, 1, 28, 28)
    assert out["xy"].shape == (4, 2, 28, 28) and out["nrm"].shape == (4, 3, 28, 28)
    depth = frame.depth_m
    for b in range(4):
        inside = out["mask"][b]
        assert inside.sum() > 100
        # bin (i, j) centre in crop pixels -> original continuous pixel (A^-1)
        x0, y0, x1, y1 = batch.boxes_crop[b].double().numpy()
        centres = (np.arange(28) + 0.5) / 28
        cu, cv = x0 + centres * (x1 - x0) - 0.5, y0 + centres * (y1 - y0) - 0.5
        A = batch.transforms[b].matrix
        u, v = (cu - A[0, 2]) / A[0, 0], (cv - A[1, 2]) / A[1, 1]
        checked = 0
        for i in range(28):
            for j in range(28):
                r, c = int(np.floor(v[i])), int(np.floor(u[j]))
                if not targets[b].mask_visib[max(r - 1, 0) : r + 3, max(c - 1, 0) : c + 3].all():
                    continue  # near the silhouette the bin mean is over a part of the bin only
                fr, fc = v[i] - r, u[j] - c
                bilinear = (
                    depth[r, c] * (1 - fr) * (1 - fc)
                    + depth[r, c + 1] * (1 - fr) * fc
                    + depth[r + 1, c] * fr * (1 - fc)
                    + depth[r + 1, c + 1] * fr * fc
                )
                assert inside[i, j]
                assert abs(float(out["depth"][b, 0, i, j]) - bilinear) < 2e-3
                checked += 1
        assert checked > 20
        abc = out["abc"][b][:, inside]
        assert abc.min() >= -1e-4 and abc.max() <= 1 + 1e-4
        model = models[int(batch.obj_ids[b])]
        size, lo = (torch.tensor(np.array(a), dtype=torch.float32)[:, None] for a in (model.bbox_size, model.bbox_min))
        back = abc * size + lo
        assert torch.allclose(back, raw["abc"][b][:, inside], atol=1e-5)
        n = out["nrm"][b][:, inside].norm(dim=0)
        assert torch.allclose(n[n > 0], torch.ones(()), atol=1e-5)
        assert (out["depth"][b][:, ~inside] == 0).all()


def test_concat_pads_right_and_bottom(scene):
    frame, stack, _, _ = scene
    a = build_instance_batch(stack, dataclasses.replace(frame, instances=frame.instances[:1]), short_side=180)
    b = build_instance_batch(stack, dataclasses.replace(frame, instances=frame.instances[2:]), short_side=250)
    joined = concat_instance_batches([a, b])
    h, w = joined.inputs.shape[2:]
    assert (h, w) == (max(a.inputs.shape[2], b.inputs.shape[2]), max(a.inputs.shape[3], b.inputs.shape[3]))
    ha, wa = a.inputs.shape[2:]
    assert torch.equal(joined.inputs[0, :, :ha, :wa], a.inputs[0])
    assert (joined.inputs[0, :, ha:] == 0).all() and (joined.inputs[0, :, :, wa:] == 0).all()
    assert joined.valid_hw.tolist() == [[ha, wa]] + b.valid_hw.tolist()
    assert joined.indices.tolist() == [0, 0, 1] and len(joined.transforms) == 3
    # the same tensors as a zero pad of each batch then a cat, dtypes included
    for name in ("inputs", "masks_crop"):
        parts = [getattr(x, name) for x in (a, b)]
        ref = torch.cat([torch.nn.functional.pad(t, (0, w - t.shape[-1], 0, h - t.shape[-2])) for t in parts])
        assert getattr(joined, name).dtype == ref.dtype and torch.equal(getattr(joined, name), ref)
    moved = joined.to("cpu")
    assert torch.equal(moved.inputs, joined.inputs) and moved.transforms == joined.transforms


def test_empty_mask_is_skipped(scene):
    frame, stack, targets, _ = scene
    instances = list(frame.instances)
    instances[1] = dataclasses.replace(instances[1], mask_visib=np.zeros((H, W), bool), box=np.zeros(4))
    batch = build_instance_batch(stack, dataclasses.replace(frame, instances=instances))
    assert batch.indices.tolist() == [0, 2, 3] and batch.obj_ids.tolist() == [1, 10, 5]
    assert build_target_batch(targets, batch)["depth"].shape[0] == 3  # targets follow the indices
    nothing = build_instance_batch(stack, dataclasses.replace(frame, instances=[]))
    assert nothing.inputs.shape == (0, stack.data.shape[0], 224, 224) and len(nothing.transforms) == 0
    assert build_target_batch([], nothing)["mask"].shape == (0, 28, 28)


def test_error_paths(scene):
    frame, stack, targets, _ = scene
    small = InputStack(data=stack.data[:, :60], channels=stack.channels)
    with pytest.raises(ValueError, match="stack must have the frame's size"):
        build_instance_batch(small, frame)
    with pytest.raises(ValueError, match="unknown group 'pos'"):
        InstanceCropConfig(unmasked_groups_by_obj={6: ("pos",)})
    with pytest.raises(ValueError, match="groups: unknown group 'normals'"):
        build_target_batch(targets, build_instance_batch(stack, frame), groups=("depth", "normals"))
    with pytest.raises(TypeError, match="train=True needs rng"):
        build_instance_batch(stack, frame, train=True)
    no_mask = dataclasses.replace(frame.instances[0], mask_visib=None)
    with pytest.raises(ValueError, match="instance 0 .obj_id 1. has no mask"):
        build_instance_batch(stack, dataclasses.replace(frame, instances=[no_mask]))
    one = dataclasses.replace(frame, instances=[no_mask])
    box_only = build_instance_batch(stack, one, InstanceCropConfig(apply_mask=False))
    assert len(box_only) == 1 and bool(box_only.centroid_valid[0])
    odd = InputStack(data=stack.data[:2], channels=("r", "q"))
    with pytest.raises(ValueError, match="stack channel 'q'"):
        warp_input_stack(odd, AffineCrop.crop((0, 0, 10, 10)))
    with pytest.raises(ValueError, match="obj_id"):
        build_target_batch(targets[::-1], build_instance_batch(stack, frame))
    with pytest.raises(ValueError, match="mask_jitter_kernels must be odd"):
        InstanceCropConfig(mask_jitter_kernels=(3, 4))


# --------------------------------------------------------------------------------------------
# the fast warp equals the straightforward computation (issue 21)
# --------------------------------------------------------------------------------------------
def shifted(mask: np.ndarray, dx: int) -> np.ndarray:
    """The mask moved dx px to the right (no wrap-around)."""
    out = np.zeros_like(mask)
    out[:, dx:] = mask[:, : mask.shape[1] - dx]
    return out


def reference_batch(stack: InputStack, frame: RGBDFrame, dets: Detections, cfg: InstanceCropConfig, batch):
    """Inputs, masks and centroids of ``batch`` computed item by item the plain way: each group warped
    by ``apply_image`` as one (H, W, c) image (rgb linear; d, x, y, normals nearest), u, v, PE
    written over the whole crop then zeroed where the warp has no content, then every masked
    channel zeroed outside the warped mask; centroids by ``inv(K)`` over the full mask."""
    from uni6d.data.instance_inputs import _encode_channel, _source_coords  # the closed-form values

    names = stack.channels
    groups = {
        "linear": [i for i, c in enumerate(names) if c in ("r", "g", "b")],
        "nearest": [i for i, c in enumerate(names) if c in ("d", "x", "y", "nx", "ny", "nz")],
    }
    closed = [i for i, c in enumerate(names) if c in ("u", "v") or c.startswith("pe_")]
    inputs, masks, centroids = [], [], []
    for b, t in enumerate(batch.transforms):
        w, h = t.out_size
        data = np.zeros((len(names), h, w), np.float32)
        for interpolation, idx in groups.items():
            hwc = np.ascontiguousarray(stack.data[idx].transpose(1, 2, 0))
            data[idx] = t.apply_image(hwc, interpolation).reshape(h, w, -1).transpose(2, 0, 1)
        u, v = _source_coords(t, W, H)
        for i in closed:
            c = names[i]
            if c in ("u", "v"):
                data[i] = u[None, :] if c == "u" else v[:, None]
            else:
                data[i] = _encode_channel(c, u, v)[None, :] if c.endswith("_u") else _encode_channel(c, u, v)[:, None]
        content = t.apply_image(np.ones((H, W), np.uint8), "nearest") > 0
        data[closed] = np.where(content, data[closed], np.float32(0))
        k = int(batch.indices[b])
        mask_full = dets.masks[k]
        mask = t.apply_image(mask_full.astype(np.uint8), "nearest") > 0
        if cfg.apply_mask and cfg.crop:
            unmasked_pe = "pe" in cfg.unmasked_groups(dets.obj_ids[k])
            rows = [i for i, c in enumerate(names) if not (c.startswith("pe_") and unmasked_pe)]
            data[rows] = np.where(mask, data[rows], np.float32(0))
        vv, uu = np.nonzero(mask_full & (frame.depth_m > 0))
        rays = np.linalg.inv(frame.K) @ np.stack([uu, vv, np.ones_like(uu)])
        inputs.append(data)
        masks.append(mask)
        centroids.append((rays * frame.depth_m[vv, uu]).mean(axis=1))
    return np.stack(inputs), np.stack(masks), np.array(centroids)


@pytest.mark.parametrize(
    "cfg",
    [LINEMOD_CROP_CONFIG, InstanceCropConfig(apply_mask=False), InstanceCropConfig(crop=False)],
    ids=["mask_linemod", "box_only", "no_crop"],
)
def test_fast_crops_equal_the_straightforward_computation(scene, cfg):
    frame, stack, _, _ = scene
    masks = [inst.mask_visib for inst in frame.instances]
    x0, _, x1, _ = box_from_mask(masks[0])
    masks += [shifted(masks[0], int(W - (x0 + x1) / 2)), shifted(masks[2], 9)]  # one cut by the right border
    masks = np.stack(masks)
    boxes = np.stack([box_from_mask(m) for m in masks])
    boxes[5] += [-3.3, 1.7, 2.1, -0.6]  # a box that is not the tight box of its mask
    dets = Detections(obj_ids=[1, 2, 10, 5, 1, 10], scores=np.linspace(0.9, 0.4, 6), boxes=boxes, masks=masks)
    empty = dataclasses.replace(frame, instances=[])
    batch = build_instance_batch(stack, empty, cfg, detections=dets)
    assert len(batch) == 6 and batch.inputs.dtype == torch.float32
    if cfg.crop:
        assert not (batch.transforms[4].apply_image(np.ones((H, W), np.uint8), "nearest") > 0).all()
    inputs, masks_crop, centroids = reference_batch(stack, empty, dets, cfg, batch)
    assert np.array_equal(batch.inputs.numpy(), inputs)
    assert np.array_equal(np.signbit(batch.inputs.numpy()), np.signbit(inputs))  # no -0.0 where the reference has 0
    assert np.array_equal(batch.masks_crop.numpy(), masks_crop)
    assert np.allclose(batch.centroids.numpy(), centroids, rtol=0, atol=1e-6)
    for b, t in enumerate(batch.transforms):  # the public warp of one crop is the same warp, unmasked
        if not (cfg.apply_mask and cfg.crop):
            assert np.array_equal(warp_input_stack(stack, t).data, inputs[b])


def test_a_singular_K_is_refused_by_name(scene):
    frame, stack, _, _ = scene
    broken = dataclasses.replace(frame)
    broken.K = np.array([[0.0, 0, 80], [0, 100.0, 60], [0, 0, 1]])  # fx = 0: no inverse
    with pytest.raises(ValueError, match="frame.K"):
        build_instance_batch(stack, broken)


# --------------------------------------------------------------------------------------------
# a stack of a window of the image
# --------------------------------------------------------------------------------------------
def _window_of(frame: RGBDFrame, targets, k: int, margin: int):
    """Instance k alone: the full frame, and the window of its box grown by ``margin`` px."""
    inst = frame.instances[k]
    x0, y0, x1, y1 = (int(v) for v in inst.box)
    x0, y0, x1, y1 = max(x0 - margin, 0), max(y0 - margin, 0), min(x1 + margin, W), min(y1 + margin, H)
    win = (slice(y0, y1), slice(x0, x1))
    single = dataclasses.replace(frame, instances=[inst])
    K_win = frame.K.copy()
    K_win[0, 2] -= x0
    K_win[1, 2] -= y0
    window = RGBDFrame(
        rgb=frame.rgb[win].copy(),
        depth_m=frame.depth_m[win].copy(),
        K=K_win,
        instances=[dataclasses.replace(inst, mask_visib=inst.mask_visib[win], box=None)],
    )
    t = targets[k]
    cut = dataclasses.replace(
        t,
        mask_visib=t.mask_visib[win],
        mask_full=t.mask_full[win],
        depth_m=t.depth_m[win],
        xyz=t.xyz[(slice(None),) + win],
        normals=t.normals[(slice(None),) + win],
        abc=t.abc[(slice(None),) + win],
    )
    stack = build_input_stack(window.rgb, window.depth_m, window.K, SPEC, origin=(x0, y0), image_size=(W, H))
    return single, [t], window, [cut], stack


@pytest.mark.parametrize("train", [False, True])
def test_a_windows_batch_is_the_images(scene, train):
    frame, stack, targets, models = scene
    for k in range(4):
        single, single_targets, window, window_targets, win_stack = _window_of(frame, targets, k, 24)
        assert win_stack.is_window and window.width < W
        rng_a, rng_b = (np.random.default_rng(k) if train else None for _ in range(2))
        full = build_instance_batch(stack, single, rng=rng_a, train=train)
        part = build_instance_batch(win_stack, window, rng=rng_b, train=train)
        # every channel, u, v and PE included, bit for bit: the crop lies in the window, whose
        # pixels the warps read through the image's affine (normals: > 7 px from its border)
        assert part.channels == full.channels
        assert torch.equal(part.inputs, full.inputs) and torch.equal(part.masks_crop, full.masks_crop)
        assert channel(part, "u")[0][part.masks_crop[0].numpy()].min() > 0  # real UV was compared
        for name in ("boxes_crop", "boxes_image", "K_crop", "centroids", "centroid_valid", "image_hw", "valid_hw"):
            assert torch.equal(getattr(part, name), getattr(full, name)), name
        assert part.transforms == full.transforms  # image -> crop
        assert part.image_hw[0].tolist() == [H, W]
        t_full = build_target_batch(single_targets, full, models=models)
        t_part = build_target_batch(window_targets, part, models=models, origin=win_stack.origin)
        assert all(torch.equal(t_part[g], t_full[g]) for g in t_full) and t_full["mask"].sum() > 100


def test_a_window_refuses_detections_and_targets_outside_it(scene):
    frame, stack, targets, _ = scene
    _, _, window, window_targets, win_stack = _window_of(frame, targets, 0, 10)
    dets = Detections(
        obj_ids=np.array([1]),
        scores=np.ones(1),
        boxes=window.instances[0].box[None],
        masks=window.instances[0].mask_visib[None],
    )
    with pytest.raises(ValueError, match="detections need the whole image's stack"):
        build_instance_batch(win_stack, window, detections=dets)
    batch = build_instance_batch(win_stack, window)
    with pytest.raises(ValueError, match="do not lie inside"):
        build_target_batch(window_targets, batch, origin=(W, 0))
    with pytest.raises(ValueError, match="maps are"):  # window targets without their origin
        build_target_batch(window_targets, batch)


def test_the_warp_matrix_is_box_to_affines_bit_for_bit():
    from uni6d.data.instance_inputs import _box_matrix
    from uni6d.geometry import box_to_affine

    rng = np.random.default_rng(0)
    for _ in range(500):
        x0, y0 = rng.uniform(-50, 400, 2)
        w, h = rng.uniform(0.5, 300, 2)
        size = tuple(int(v) for v in rng.integers(1, 400, 2))
        box = (x0, y0, x0 + w, y0 + h)
        np.testing.assert_array_equal(_box_matrix(box, size), box_to_affine(np.array(box), size))
