"""`uni6d live`: a RealSense recording made with pyrealsense2's software device (no camera), a
dataset split as a recorded stream, and bad frames skipped with a count."""

import dataclasses
import gc
import time
import types

import numpy as np
import pytest

from uni6d.cli import main
from uni6d.data import open_dataset
from uni6d.structures import RGBDFrame


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """Tiny frames and a Uni6D network trained on them for one step (one checkpoint, no step 1)."""
    from uni6d.synth.generate import generate_dataset, synth_preset

    root = tmp_path_factory.mktemp("live")
    generate_dataset(root / "data", synth_preset("tiny", seed=0), workers=1, progress=False)
    assert main(["train", "--step", "pose", "--method", "uni6d", "--config", "tiny", "--data", str(root / "data"),
                 "--out", str(root / "run"), "--set", "optim.max_iters=1"]) == 0  # fmt: skip
    return root / "data", root / "run" / "final.pth"


def _record(path, frames, depth_scale=0.001):
    """Write frames into a RealSense recording through a software device (depth z16, colour rgb8)."""
    from uni6d.streams import import_pyrealsense2

    rs = import_pyrealsense2()
    h, w = frames[0].rgb.shape[:2]
    K = frames[0].K
    intr = rs.intrinsics()
    intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    intr.model, intr.coeffs = rs.distortion.none, [0.0] * 5
    dev = rs.software_device()
    sensors, profiles = [], []
    for k, (name, kind, fmt, bpp) in enumerate((("Depth", rs.stream.depth, rs.format.z16, 2),
                                                ("Color", rs.stream.color, rs.format.rgb8, 3))):  # fmt: skip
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
    from uni6d.streams import import_pyrealsense2

    try:
        import_pyrealsense2()
    except ImportError as exc:
        pytest.skip(f"pyrealsense2 is not usable here: {exc}")
    data, ckpt = tiny
    frames = [d.load_frame(i) for d in (open_dataset(data, split=s) for s in ("train_pbr", "test")) for i in d.frame_ids()]
    # the SDK's syncer may lose the first frames of a recording (up to three seen, 1 run in ~10),
    # so it starts with four warm-up frames that match none of the others (inverted colours)
    warmup = [dataclasses.replace(frames[0], rgb=255 - frames[0].rgb) for _ in range(4)]
    rec = _record(tmp_path / "rec.db3", warmup + frames)
    from uni6d.streams import RealSenseStream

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
    assert main(["live", "--checkpoint", str(ckpt), "--bag", str(rec), "--out", str(out), "--min-score", "0",
                 "--max-frames", "4"]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert "4 frames, 0 skipped" in printed and "FPS" in printed
    assert len(list((out / "overlays").glob("*.png"))) == 4


def test_a_dataset_split_is_a_recorded_stream(tiny, tmp_path, capsys):
    data, ckpt = tiny
    out = tmp_path / "live"
    assert main(["live", "--checkpoint", str(ckpt), "--data", str(data), "--split", "test", "--max-frames", "2",
                 "--out", str(out)]) == 0  # fmt: skip
    assert "2 frames, 0 skipped" in capsys.readouterr().out
    assert len(list((out / "overlays").glob("*.png"))) == 2


def test_bad_frames_are_skipped_and_counted(tiny, tmp_path):
    from uni6d.estimator import PoseEstimator
    from uni6d.streams import run_stream

    data, ckpt = tiny
    est = PoseEstimator.from_checkpoints(None, ckpt, min_score=0.0)
    good = open_dataset(data, split="test").load_frame(open_dataset(data, split="test").frame_ids()[0])
    # what a broken source can deliver (RGBDFrame itself refuses a size mismatch)
    bad_shape = types.SimpleNamespace(rgb=good.rgb, depth_m=good.depth_m[:-1], K=good.K, frame_id="bad1")
    in_mm = RGBDFrame(rgb=good.rgb, depth_m=good.depth_m * 1000, K=good.K, frame_id="bad2")  # millimetres
    stats = run_stream(est, [good, bad_shape, in_mm, good], out_dir=tmp_path, progress=False)
    assert (stats.frames, stats.skipped) == (2, 2) and len(stats.frame_ms) == 2 and stats.fps > 0


def test_realsense_framesets_without_depth_are_skipped():
    from uni6d.streams import RealSenseStream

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
