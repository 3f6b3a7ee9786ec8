"""`uni6d live`: a RealSense recording made with pyrealsense2's software device (no camera), a
dataset split as a recorded stream, and bad frames skipped with a count."""

import dataclasses
import gc
import time
import types

import numpy as np
import pytest

from uni6d.apps.cli import main
from uni6d.data import open_dataset
from uni6d.structures import RGBDFrame


@pytest.fixture(scope="module")
def tiny(tiny_data, tiny_runs):
    """Tiny frames and a Uni6D network trained on them (one checkpoint, no step 1)."""
    return tiny_data, tiny_runs["uni6d"] / "final.pth"


def _record(path, frames, depth_scale=0.001):
    """Write frames into a RealSense recording through a software device (depth z16, colour rgb8)."""
    from uni6d.apps.streams import import_pyrealsense2

    rs = import_pyrealsense2()
    h, w = frames[0].rgb.shape[:2]
    K = frames[0].K
    intr = rs.intrinsics()
    intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    intr.model, intr.coeffs = rs.distortion.none, [0.0] * 5
    dev = rs.software_device()
    sensors, profiles = [], []
    for k, (name, kind, fmt, bpp) in enumerate(
        (("Depth", rs.stream.depth, rs.format.z16, 2), ("Color", rs.stream.color, rs.format.rgb8, 3))
    ):
        sensor = dev.add_sensor(name)
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid, vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = kind, 0, k, w, h, 30, bpp, fmt
        vs.intrinsics = intr
        sensors.append(sensor)
        profiles.append(sensor.add_video_stream(vs))
    sensors[0].add_read_only_option(rs.option.depth_units, depth_scale)
    ext = rs.extrinsics()
    ext.rotation, ext.translation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], [0.0, 0.0, 0.0]
    profiles[0].register_extrinsics_to(profiles[1], ext)
    recorder = rs.recorder(str(path), dev)
    queue = rs.frame_queue(10)
    for sensor, profile in zip(sensors, profiles):
        sensor.open(profile)
        sensor.start(queue)
    # one more copy of the last frame: the software recorder may drop the newest frame at teardown
    for n, frame in enumerate([*frames, frames[-1]]):
        z = np.round(frame.depth_m / depth_scale).astype(np.uint16)
        for sensor, profile, pixels, bpp in ((sensors[0], profiles[0], z, 2), (sensors[1], profiles[1], frame.rgb, 3)):
            f = rs.software_video_frame()
            f.pixels, f.stride, f.bpp = np.ascontiguousarray(pixels), w * bpp, bpp
            f.timestamp, f.domain, f.frame_number = n * 33.0, rs.timestamp_domain.hardware_clock, n
            f.profile = profile.as_video_stream_profile()
            sensor.on_video_frame(f)
        time.sleep(0.05)  # the recorder stamps arrival times; frames injected at once can merge
    for sensor in sensors:
        sensor.stop()
        sensor.close()
    # the recorder writes the file when the last reference to it and to the device goes
    del recorder, dev, sensors, profiles, queue, sensor, profile
    gc.collect()
    return path


def test_a_realsense_recording_plays_through_the_estimator(tiny, tmp_path, capsys):
    from uni6d.apps.streams import import_pyrealsense2

    try:
        import_pyrealsense2()
    except ImportError as exc:
        pytest.skip(f"pyrealsense2 is not usable here: {exc}")
    data, ckpt = tiny
    frames = [
        d.load_frame(i) for d in (open_dataset(data, split=s) for s in ("train_pbr", "test")) for i in d.frame_ids()
    ]
    # the SDK's syncer may lose the first frames of a recording (up to three seen, 1 run in ~10),
    # so it starts with four warm-up frames that match none of the others (inverted colours)
    warmup = [dataclasses.replace(frames[0], rgb=255 - frames[0].rgb) for _ in range(4)]
    rec = _record(tmp_path / "rec.db3", warmup + frames)
    from uni6d.apps.streams import RealSenseStream

    stream = RealSenseStream(path=rec)
    played_all = list(stream)
    assert stream.skipped == 0 and len(played_all) <= len(warmup) + len(frames) + 1
    matched = [(next((k for k, f in enumerate(frames) if np.array_equal(p.rgb, f.rgb)), None), p) for p in played_all]
    index = [k for k, _ in matched if k is not None]
    played = [p for k, p in matched if k is not None]
    # every recorded frame, in order, without gaps; the teardown may lose the last one
    assert index[0] == 0 and index == sorted(index) and set(index) == set(range(index[-1] + 1))
    assert len(set(index)) >= len(frames) - 1
    # the colour stream's intrinsics and the depth in metres (1 mm steps), aligned pixel to pixel
    np.testing.assert_allclose(played[0].K, frames[0].K, atol=1e-3)  # every split has the same camera
    valid = frames[index[0]].depth_m > 0
    kept = valid & (played[0].depth_m > 0)  # rs.align leaves a few edge pixels empty
    assert kept.sum() > 0.95 * valid.sum()  # 97.6 % here
    first = frames[index[0]]
    error = np.abs(played[0].depth_m[kept] - first.depth_m[kept])
    # 1 mm steps; rs.align re-projects every pixel, so on slanted surfaces and at edges some take
    # a neighbour's depth (measured: median 0.3 mm, 99th percentile 2.3 mm)
    assert np.median(error) < 0.001 and np.percentile(error, 99) < 0.005
    out = tmp_path / "live"
    assert (
        main(
            [
                "live",
                "--checkpoint",
                str(ckpt),
                "--bag",
                str(rec),
                "--out",
                str(out),
                "--min-score",
                "0",
                "--max-frames",
                "4",
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "4 frames, 0 skipped" in printed and "FPS" in printed
    assert len(list((out / "overlays").glob("*.png"))) == 4


def test_a_dataset_split_is_a_recorded_stream(tiny, tmp_path, capsys):
    data, ckpt = tiny
    out = tmp_path / "live"
    assert (
        main(
            [
                "live",
                "--checkpoint",
                str(ckpt),
                "--data",
                str(data),
                "--split",
                "test",
                "--max-frames",
                "2",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert "2 frames, 0 skipped" in capsys.readouterr().out
    assert len(list((out / "overlays").glob("*.png"))) == 2


def test_bad_frames_are_skipped_and_counted(tiny, tmp_path):
    from uni6d.apps.streams import run_stream
    from uni6d.inference.estimator import PoseEstimator

    data, ckpt = tiny
    est = PoseEstimator.from_checkpoints(None, ckpt, min_score=0.0)
    good = open_dataset(data, split="test").load_frame(open_dataset(data, split="test").frame_ids()[0])
    # what a broken source can deliver (RGBDFrame itself refuses a size mismatch)
    bad_shape = types.SimpleNamespace(rgb=good.rgb, depth_m=good.depth_m[:-1], K=good.K, frame_id="bad1")
    # millimetres (RGBDFrame refuses them too, so a source that builds no RGBDFrame)
    in_mm = types.SimpleNamespace(rgb=good.rgb, depth_m=good.depth_m * 1000, K=good.K, frame_id="bad2")
    stats = run_stream(est, [good, bad_shape, in_mm, good], out_dir=tmp_path, progress=False)
    assert (stats.frames, stats.skipped) == (2, 2) and len(stats.frame_ms) == 2 and stats.fps > 0


def test_realsense_framesets_without_depth_are_skipped():
    from uni6d.apps.streams import RealSenseStream

    class Missing:
        def get_depth_frame(self):
            return None

        def get_color_frame(self):
            return object()

    assert RealSenseStream()._convert(Missing(), 1) is None


def test_live_mistakes_are_one_line_errors(tiny, tmp_path, capsys):
    data, ckpt = tiny
    assert main(["live", "--checkpoint", str(ckpt), "--out", str(tmp_path)]) == 2
    assert "give one source" in capsys.readouterr().err
    assert main(["live", "--checkpoint", str(ckpt), "--data", str(data), "--split", "test"]) == 2
    assert "--out DIR" in capsys.readouterr().err
    assert main(["live", "--checkpoint", str(ckpt), "--bag", str(tmp_path / "none.db3"), "--out", str(tmp_path)]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["live", "--checkpoint", str(ckpt), "--data", str(data), "--split", "test", "--show"]) == 2
    assert "--show needs OpenCV with a GUI" in capsys.readouterr().err


class _FakeVideo:
    """A pyrealsense2 depth or colour frame, as far as ``RealSenseStream._convert`` reads it."""

    def __init__(self, data):
        self.data = data
        intrinsics = types.SimpleNamespace(fx=50.0, fy=50.0, ppx=7.5, ppy=5.5)
        self.profile = types.SimpleNamespace(
            as_video_stream_profile=lambda: types.SimpleNamespace(intrinsics=intrinsics)
        )

    def get_data(self):
        return self.data


def _frameset(z):
    rgb = np.full((*z.shape, 3), 128, np.uint8)
    return types.SimpleNamespace(get_depth_frame=lambda: _FakeVideo(z), get_color_frame=lambda: _FakeVideo(rgb))


def test_realsense_depth_goes_through_the_unit_rule():
    from uni6d.apps.streams import RealSenseStream

    stream = RealSenseStream()
    stream.depth_scale = 0.001
    z = np.full((12, 16), 800, np.uint16)  # 0.8 m
    z[3, 4] = 65535  # one saturated pixel (65.5 m): missing, not a reason to drop the frame
    frame = stream._convert(_frameset(z), 1)
    assert frame is not None and frame.depth_m[3, 4] == 0 and frame.depth_m[0, 0] == np.float32(0.8)
    assert frame.depth_stats.n_out_of_range == 1 and frame.depth_stats.n_valid == 12 * 16 - 1
    # a camera's first framesets can carry no depth: skipped with the reason, not yielded
    assert stream._convert(_frameset(np.zeros((12, 16), np.uint16)), 2) is None
    assert "no valid pixel" in stream.last_skip_reason
    stream.depth_scale = 1e-6  # a scale 1000x too small: objects at 0.8 mm
    assert stream._convert(_frameset(z), 3) is None and "depth scale looks wrong" in stream.last_skip_reason


def test_run_stream_counts_the_out_of_range_depth_pixels():
    from uni6d.apps.streams import run_stream

    depth = np.full((6, 8), 0.7, np.float32)
    depth[0, :3] = 65.535  # three saturated pixels
    frame = RGBDFrame(rgb=np.zeros((6, 8, 3), np.uint8), depth_m=depth, K=np.diag([50.0, 50.0, 1.0]))
    seen = []
    estimator = types.SimpleNamespace(predict=lambda rgb, d, K: seen.append(d.copy()) or [])
    stats = run_stream(estimator, [frame, frame], progress=False)
    assert (stats.frames, stats.depth_out_of_range_px) == (2, 6)
    assert "6 depth pixels out of range" in stats.summary()
    assert all((d[0, :3] == 0).all() and (d[1:] == np.float32(0.7)).all() for d in seen)  # the estimator gets 0 there
