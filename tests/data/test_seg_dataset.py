import numpy as np
import pytest
import torch

from uni6d.config import DataConfig, InputConfig, SegAugConfig, SegConfig
from uni6d.data.base import DatasetInfo, PoseDataset
from uni6d.data.compose import MixedDataset
from uni6d.data.image_io import write_depth_png, write_png
from uni6d.data.seg_dataset import SegTrainingSet, collate_fn, frame_to_input, stack_seg_input, warped_uv_map
from uni6d.data.transforms import AffineCrop
from uni6d.geometry import fill_depth_holes, uv_map
from uni6d.structures import Instance, RGBDFrame, box_from_mask

H, W = 60, 80
NO_AUG = SegAugConfig(short_sides=(), crop_p=0.0, depth_holes_p=0.0, photometric_p=0.0)
AUG = SegAugConfig(short_sides=(40, 72, 90), max_long=150, crop_p=0.5, depth_holes_p=0.5, photometric_p=0.5)


def make_frame(index: int, frame_id: str) -> RGBDFrame:
    """Three objects (obj 1, 2 and a low-visibility obj 3) on a textured plane, depth with holes."""
    rng = np.random.default_rng(index)
    rgb = rng.integers(0, 256, (H, W, 3)).astype(np.uint8)
    depth = np.full((H, W), 1.2, np.float32)
    depth[rng.random((H, W)) < 0.05] = 0.0
    v, u = np.mgrid[0:H, 0:W]
    shift = index % 3
    specs = [(1, (10 + shift, 8, 30, 25), 1.0), (2, (45, 30 + shift, 70, 52), 0.9), (3, (60, 5, 75, 15), 0.05)]
    instances = []
    for obj_id, (x0, y0, x1, y1), visib in specs:
        mask = (u >= x0) & (u < x1) & (v >= y0) & (v < y1)
        rgb[mask] = (50 * obj_id, 200, 30)
        depth[mask] = 0.5 + 0.1 * obj_id
        instances.append(
            Instance(obj_id=obj_id, R_m2c=np.eye(3), t_m2c=[0, 0, 0.6], mask_visib=mask, visib_fract=visib)
        )
    K = np.array([[80.0, 0, 39.5], [0, 80.0, 29.5], [0, 0, 1]])
    return RGBDFrame(rgb=rgb, depth_m=depth, K=K, instances=instances, frame_id=frame_id, im_id=index)


class FramesDataset(PoseDataset):
    def __init__(self, n: int, name: str = "syn", frame_fn=make_frame) -> None:
        self.root, self.split = f"/mem/{name}", "train"
        self.info = DatasetInfo(name=name, obj_ids=(1, 2, 3))
        self._ids = [f"000001/{i:06d}" for i in range(n)]
        self._frame_fn = frame_fn

    def frame_ids(self):
        return list(self._ids)

    def load_frame(self, frame_id):
        return self._frame_fn(self._ids.index(frame_id), frame_id)

    def _load_models(self):
        return {}


def cfg(aug: SegAugConfig = AUG, **input_kw) -> SegConfig:
    return SegConfig(input=InputConfig(**{"fill": "fast", **input_kw}), aug=aug, data=DataConfig(min_visib_fract=0.1))


def same(a, b) -> bool:
    return torch.equal(a[0], b[0]) and a[1].keys() == b[1].keys() and all(torch.equal(a[1][k], b[1][k]) for k in a[1])


def test_samples_are_a_function_of_seed_epoch_and_index():
    ds = SegTrainingSet(FramesDataset(4), cfg(uv=True), seed=7)
    first = [ds[i] for i in range(4)]
    again = SegTrainingSet(FramesDataset(4), cfg(uv=True), seed=7)
    assert all(same(again[i], first[i]) for i in (3, 0, 2, 1))  # any order, a fresh object
    ds.set_epoch(1)
    assert not all(same(ds[i], first[i]) for i in range(4))
    ds.set_epoch(0)
    assert all(same(ds[i], first[i]) for i in range(4))
    other = SegTrainingSet(FramesDataset(4), cfg(uv=True), seed=8)
    assert not all(same(other[i], first[i]) for i in range(4))
    assert len({tuple(img.shape) for img, _ in first}) > 1  # the multi-scale resize drew several sizes


def test_labels_follow_class_ids_and_unusable_instances_are_dropped():
    ds = SegTrainingSet(FramesDataset(2), cfg(NO_AUG), class_ids=(2, 1, 3), train=False)
    image, target = ds[0]
    # obj 3 has visib_fract 0.05 < min_visib_fract 0.1: dropped
    assert target["obj_ids"].tolist() == [1, 2] and target["labels"].tolist() == [2, 1]
    assert target["labels"].dtype == torch.int64 and target["masks"].dtype == torch.uint8
    assert target["boxes"].tolist() == [[10, 8, 30, 25], [45, 30, 70, 52]]
    only_two = SegTrainingSet(FramesDataset(2), cfg(NO_AUG), class_ids=(2,), train=False)
    assert only_two[0][1]["labels"].tolist() == [1]  # objects outside class_ids become background
    assert SegTrainingSet(FramesDataset(2), cfg(NO_AUG)).class_ids == (1, 2, 3)  # default: the dataset's ids

    def with_hidden(index, frame_id):
        frame = make_frame(index, frame_id)
        frame.instances[0] = Instance(obj_id=1, R_m2c=np.eye(3), t_m2c=[0, 0, 1], mask_visib=np.zeros((H, W), bool))
        return frame

    hidden = SegTrainingSet(FramesDataset(1, frame_fn=with_hidden), cfg(NO_AUG), train=False)
    assert hidden[0][1]["obj_ids"].tolist() == [2]  # an empty mask is dropped


def test_boxes_are_the_tight_boxes_of_the_warped_masks():
    ds = SegTrainingSet(FramesDataset(6), cfg(aug=SegAugConfig(short_sides=(45, 90), max_long=150, crop_p=1.0)))
    for i in range(6):
        image, target = ds[i]
        assert target["masks"].shape == (len(target["boxes"]),) + tuple(image.shape[1:])
        assert len(target["boxes"]) == 2  # the crop keeps every object
        for mask, box in zip(target["masks"], target["boxes"]):
            assert mask.any()
            np.testing.assert_array_equal(box.numpy(), box_from_mask(mask.numpy().astype(bool)).astype(np.float32))


def test_uv_is_the_original_pixel_coordinate_carried_through_crop_and_resize():
    aug = SegAugConfig(short_sides=(45, 90), max_long=150, crop_p=1.0, depth_holes_p=0.0, photometric_p=0.0)
    ds = SegTrainingSet(FramesDataset(4), cfg(aug, uv=True))
    for i in range(4):
        sample = ds.prepare(i)
        A = sample.transform.matrix
        assert not np.allclose(A, np.eye(3))  # a real crop + resize was drawn
        c, h, w = sample.image.shape
        assert c == 6
        v, u = np.mgrid[0:h, 0:w].astype(np.float64)
        u_src, v_src = (u - A[0, 2]) / A[0, 0], (v - A[1, 2]) / A[1, 1]  # p' = A p, inverted
        # exact, with sources beyond the outermost pixel centres clamped to them
        np.testing.assert_allclose(sample.image[4].numpy() * W, np.clip(u_src, 0, W - 1), atol=1e-4)
        np.testing.assert_allclose(sample.image[5].numpy() * H, np.clip(v_src, 0, H - 1), atol=1e-4)
        # what warping the full-resolution UV map gives, away from the zero border of the warp
        warped = sample.transform.apply_image(uv_map(H, W).transpose(1, 2, 0), "linear")
        np.testing.assert_allclose(
            sample.image[4:, 1:-1, 1:-1].numpy(), warped.transpose(2, 0, 1)[:, 1:-1, 1:-1], atol=0.05 / W
        )
        # UV of the output image itself would be a different map
        assert np.abs(sample.image[4].numpy() - uv_map(h, w)[0]).max() > 0.05
        # and K moved with the same transform
        np.testing.assert_allclose(sample.frame.K, A @ make_frame(i, "x").K)


def test_warped_uv_map_is_zero_where_the_warp_has_no_content():
    crop = AffineCrop((-10, -5, 40, 30), (50, 35))  # a plain crop reaching past the top-left corner
    uv = warped_uv_map(crop, (W, H))
    assert uv.shape == (2, 35, 50)
    assert (uv[:, :5] == 0).all() and (uv[:, :, :10] == 0).all()
    np.testing.assert_allclose(uv[0, 5:, 10:], uv_map(H, W)[0, :30, :40], atol=1e-7)
    np.testing.assert_allclose(uv[1, 5:, 10:], uv_map(H, W)[1, :30, :40], atol=1e-7)
    np.testing.assert_array_equal(warped_uv_map(AffineCrop.identity((W, H)), (W, H)), uv_map(H, W))


def test_frame_to_input_channels_and_units():
    frame = make_frame(0, "000001/000000")
    x = frame_to_input(frame, cfg(uv=True, depth_divisor=2.0))
    assert x.shape == (6, H, W) and x.dtype == torch.float32
    np.testing.assert_allclose(x[:3].numpy(), frame.rgb.transpose(2, 0, 1) / 255.0, atol=1e-7)
    filled = fill_depth_holes(frame.depth_m, method="fast")
    assert (frame.depth_m == 0).any() and (filled > 0).all()
    np.testing.assert_allclose(x[3].numpy(), filled / 2.0, rtol=1e-6)
    np.testing.assert_array_equal(x[4:].numpy(), uv_map(H, W))
    # un-augmented training samples are exactly the inference input
    image, _ = SegTrainingSet(FramesDataset(1), cfg(NO_AUG, uv=True, depth_divisor=2.0), train=False)[0]
    assert torch.equal(image, x)
    rgb_only = frame_to_input(frame, cfg(depth=False))
    assert rgb_only.shape == (3, H, W)


def test_background_replacement_of_synthetic_frames_only(tmp_path):
    write_png(tmp_path / "wall.png", np.full((200, 300, 3), (0, 255, 0), np.uint8))
    write_depth_png(tmp_path / "wall_depth.png", np.full((200, 300), 1.75, np.float32), 1e-3)
    (tmp_path / "notes.txt").write_text("not an image")
    aug = SegAugConfig(short_sides=(), crop_p=0.0, depth_holes_p=0.0, photometric_p=0.0, background_dir=str(tmp_path))
    ds = SegTrainingSet(FramesDataset(2), cfg(aug, fill="none", depth_divisor=1.0))
    assert [p.name for p, _ in ds.backgrounds] == ["wall.png"] and ds.backgrounds[0][1].name == "wall_depth.png"
    sample = ds.prepare(0)
    frame = make_frame(0, "x")
    inside = np.any([inst.mask_visib for inst in frame.instances], axis=0)
    rgb = sample.frame.rgb
    assert (rgb[~inside] == (0, 255, 0)).all() and (rgb[inside] == frame.rgb[inside]).all()
    np.testing.assert_allclose(sample.image[3].numpy()[~inside], 1.75)
    np.testing.assert_array_equal(sample.image[3].numpy()[inside], frame.depth_m[inside])

    mixed = MixedDataset(FramesDataset(2, "syn"), FramesDataset(2, "real"), 1.0)
    mixed_ds = SegTrainingSet(mixed, cfg(aug, fill="none"))
    assert (mixed_ds.prepare(0).frame.rgb[~inside] == (0, 255, 0)).all()  # syn0:...
    assert np.array_equal(mixed_ds.prepare(2).frame.rgb, frame.rgb)  # real:... keeps its background


def test_collate_and_dataloader():
    ds = SegTrainingSet(FramesDataset(3), cfg())
    images, targets = next(iter(torch.utils.data.DataLoader(ds, batch_size=3, collate_fn=collate_fn)))
    assert len(images) == len(targets) == 3 and all(img.shape[0] == 4 for img in images)
    assert all(set(t) == {"boxes", "labels", "masks", "obj_ids"} for t in targets)


def test_stack_seg_input_and_errors(tmp_path):
    frame = make_frame(0, "x")
    with pytest.raises(ValueError, match="uv"):
        stack_seg_input(frame.rgb, frame.depth_m, None, cfg(uv=True).input.spec())
    with pytest.raises(ValueError, match="xy"):
        SegTrainingSet(FramesDataset(1), cfg(xy=True))
    with pytest.raises(ValueError, match="nrm, pe"):
        frame_to_input(frame, cfg(nrm=True, pe=True))
    with pytest.raises(ValueError, match="background_dir"):
        SegTrainingSet(FramesDataset(1), cfg(SegAugConfig(background_dir=str(tmp_path / "missing"))))
    with pytest.raises(ValueError, match="background_dir.*no .png"):
        SegTrainingSet(FramesDataset(1), cfg(SegAugConfig(background_dir=str(tmp_path))))
    with pytest.raises(ValueError, match="class_ids"):
        SegTrainingSet(FramesDataset(1), cfg(), class_ids=(1, 1))
    with pytest.raises(ValueError, match="epoch"):
        SegTrainingSet(FramesDataset(1), cfg()).set_epoch(-1)
    with pytest.raises(IndexError, match="index"):
        SegTrainingSet(FramesDataset(1), cfg())[1]

    def maskless(index, frame_id):
        frame = make_frame(index, frame_id)
        frame.instances[1] = Instance(obj_id=2, R_m2c=np.eye(3), t_m2c=[0, 0, 1], box=[0, 0, 4, 4])
        return frame

    with pytest.raises(ValueError, match="000001/000000.*obj_id 2.*mask_visib"):
        SegTrainingSet(FramesDataset(1, frame_fn=maskless), cfg())[0]
