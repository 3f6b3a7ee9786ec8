import numpy as np
import pytest

from uni6d.structures import (
    Detections,
    Instance,
    PoseEstimate,
    RGBDFrame,
    box_from_bop_xywh,
    box_from_mask,
    box_from_xywh,
)


def test_box_from_xywh_and_mask_agree():
    mask = np.zeros((8, 12), bool)
    mask[2:5, 3:10] = True  # rows 2..4, columns 3..9
    np.testing.assert_array_equal(box_from_mask(mask), [3, 2, 10, 5])
    np.testing.assert_array_equal(box_from_xywh([3, 2, 7, 3]), [3, 2, 3 + 7, 2 + 3])
    np.testing.assert_array_equal(box_from_mask(np.zeros((4, 4), bool)), [0, 0, 0, 0])


def test_instance_box_defaults_to_visible_mask():
    mask = np.zeros((6, 6), bool)
    mask[1, 4] = True
    inst = Instance(obj_id=3, R_m2c=np.eye(3), t_m2c=[0, 0, 1], mask_visib=mask, visib_fract=0.5)
    np.testing.assert_array_equal(inst.box, [4, 1, 5, 2])
    assert inst.obj_id == 3 and inst.t_m2c.shape == (3,)


def test_instance_errors_name_the_field():
    with pytest.raises(ValueError, match="R_m2c"):
        Instance(1, np.eye(4), [0, 0, 1])
    with pytest.raises(ValueError, match="t_m2c"):
        Instance(1, np.eye(3), [0, 1])
    with pytest.raises(ValueError, match="visib_fract"):
        Instance(1, np.eye(3), [0, 0, 1], visib_fract=1.5)
    with pytest.raises(ValueError, match="mask_full"):
        Instance(1, np.eye(3), [0, 0, 1], mask_visib=np.zeros((4, 4)), mask_full=np.zeros((4, 5)))


def test_frame_validation():
    rgb = np.zeros((4, 6, 3), np.uint8)
    frame = RGBDFrame(rgb, np.zeros((4, 6), np.float64), np.eye(3), frame_id="000001/000002")
    assert frame.depth_m.dtype == np.float32 and (frame.height, frame.width) == (4, 6)
    with pytest.raises(TypeError, match="depth_scale.*000001/000002"):
        RGBDFrame(rgb, np.zeros((4, 6), np.uint16), np.eye(3), frame_id="000001/000002")
    with pytest.raises(ValueError, match="image size"):
        RGBDFrame(rgb, np.zeros((4, 5), np.float32), np.eye(3))
    with pytest.raises(ValueError, match="uint8"):
        RGBDFrame(rgb.astype(np.float32), np.zeros((4, 6), np.float32), np.eye(3))
    bad = Instance(1, np.eye(3), [0, 0, 1], mask_visib=np.zeros((3, 3), bool))
    with pytest.raises(ValueError, match="obj_id 1"):
        RGBDFrame(rgb, np.zeros((4, 6), np.float32), np.eye(3), instances=[bad])


def test_detections_lengths_must_agree():
    det = Detections(obj_ids=[1, 2], scores=[0.9, 0.5], boxes=np.zeros((2, 4)), masks=np.zeros((2, 4, 4)))
    assert len(det) == 2 and det.masks.dtype == bool and det.obj_ids.dtype == np.int64
    with pytest.raises(ValueError, match="scores"):
        Detections(obj_ids=[1, 2], scores=[0.9], boxes=np.zeros((2, 4)), masks=np.zeros((2, 4, 4)))
    with pytest.raises(ValueError, match="masks"):
        Detections(obj_ids=[1], scores=[0.9], boxes=np.zeros((1, 4)), masks=np.zeros((2, 4, 4)))


def test_pose_estimate():
    est = PoseEstimate(obj_id=5, R_m2c=np.eye(3), t_m2c=(0.1, 0.2, 0.9), score=0.75, timings_ms={"step1": 3.0})
    assert est.score == 0.75 and est.t_m2c.tolist() == [0.1, 0.2, 0.9]
    with pytest.raises(ValueError, match="box"):
        PoseEstimate(obj_id=5, R_m2c=np.eye(3), t_m2c=(0, 0, 1), box=[1, 2, 3])


def test_bop_box_width_is_last_minus_first_column():
    # bop_toolkit calc_2d_bbox: columns 3..9 -> [3, y, 9 - 3, ...]; ours ends at the last column + 1
    np.testing.assert_array_equal(box_from_bop_xywh([3, 2, 6, 2]), [3, 2, 10, 5])
    mask = np.zeros((8, 12), bool)
    mask[2:5, 3:10] = True
    np.testing.assert_array_equal(box_from_bop_xywh([3, 2, 6, 2]), box_from_mask(mask))
    np.testing.assert_array_equal(box_from_bop_xywh([-1, -1, -1, -1]), [0, 0, 0, 0])


# ------------------------------------------------------------------ depth unit rule, K, rgb hint
def _depth(value=0.8, h=4, w=6):
    depth = np.full((h, w), value, np.float32)
    depth[0, 0] = 0.0
    return depth


def test_frame_depth_far_pixels_are_missing_and_counted():
    import dataclasses

    rgb = np.zeros((4, 6, 3), np.uint8)
    depth = _depth()
    depth[1, 2] = 65.535  # a saturated sensor value: one far pixel must not reject the frame
    depth[2, 3] = np.nan
    frame = RGBDFrame(rgb, depth, np.eye(3))
    assert frame.depth_m[1, 2] == 0 and frame.depth_m[2, 3] == 0 and depth[1, 2] == np.float32(65.535)
    stats = frame.depth_stats
    assert (stats.n_valid, stats.n_out_of_range, stats.n_nonfinite) == (24 - 3, 1, 1)
    assert stats.median_m == pytest.approx(0.8)
    # dataclasses.replace (e.g. a hole-completed depth) re-runs the rule on the new map
    replaced = dataclasses.replace(frame, depth_m=np.full((4, 6), 0.5, np.float32))
    assert (replaced.depth_stats.n_valid, replaced.depth_stats.n_out_of_range) == (24, 0)


def test_frame_depth_unit_errors_name_the_frame():
    from uni6d.geometry import DepthUnitError

    rgb = np.zeros((4, 6, 3), np.uint8)
    with pytest.raises(DepthUnitError, match=r"depth_m looks like millimetres.*\(frame 000001/000002\)"):
        RGBDFrame(rgb, _depth(800.0), np.eye(3), frame_id="000001/000002")
    with pytest.raises(DepthUnitError, match=r"implausibly small.*depth scale looks wrong"):
        RGBDFrame(rgb, _depth(0.0008), np.eye(3))  # a scale 1000x too small
    with pytest.raises(DepthUnitError, match=">= 0"):
        RGBDFrame(rgb, _depth(-0.5), np.eye(3))
    empty = RGBDFrame(rgb, np.zeros((4, 6), np.float32), np.eye(3))  # crops and renders may be empty
    assert empty.depth_stats.n_valid == 0
    with pytest.raises(DepthUnitError, match="no valid pixel.*frame f1") as err:  # a frame from a sensor
        RGBDFrame(rgb, np.zeros((4, 6), np.float32), np.eye(3), frame_id="f1", require_depth=True)
    assert err.value.kind == "no-valid"


def test_frame_checks_K():
    rgb, depth = np.zeros((4, 6, 3), np.uint8), _depth()
    with pytest.raises(ValueError, match=r"K is singular.*\(frame a/b\)"):
        RGBDFrame(rgb, depth, [[1, 1, 0], [1, 1, 0], [0, 0, 1]], frame_id="a/b")
    with pytest.raises(TypeError, match="K must be a 3x3 numeric"):
        RGBDFrame(rgb, depth, [[1, 0, "a"], [0, 1, 0], [0, 0, 1]])
    with pytest.raises(ValueError, match=r"K must have shape|K must be a 3x3"):
        RGBDFrame(rgb, depth, np.eye(4))


@pytest.mark.parametrize(
    "image",
    [
        np.linspace(0.0, 1.0, 4 * 6 * 3).reshape(4, 6, 3),  # floats in [0, 1]
        np.linspace(0.0, 254.6, 4 * 6 * 3).reshape(4, 6, 3).astype(np.float32),  # floats already 0-255
        np.linspace(0, 65535, 4 * 6 * 3).reshape(4, 6, 3).astype(np.uint16),
    ],
)
def test_rgb_hint_is_a_correct_conversion(image):
    from uni6d.structures import uint8_conversion_hint

    expected = (
        np.round(image * 255) if image.max() <= 1 else np.round(image / 257 if image.dtype == np.uint16 else image)
    )
    with pytest.raises(ValueError, match="convert with") as err:
        RGBDFrame(image, _depth(), np.eye(3))
    hint = uint8_conversion_hint(image)
    assert hint in str(err.value)
    converted = eval(hint.split(" (")[0], {"np": np, "x": image})  # the expression the user is told to run
    assert converted.dtype == np.uint8
    np.testing.assert_array_equal(converted, expected.astype(np.uint8))
    assert "x * 255" not in hint or image.max() <= 1  # * 255 on 0-255 floats would overflow
