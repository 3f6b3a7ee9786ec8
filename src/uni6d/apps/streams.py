"""RGB-D streams for ``uni6d live``: an Intel RealSense camera, a recorded RealSense file, or a
folder of frames / a dataset split played as a "recorded stream".

RealSense (``pyrealsense2``, optional: ``pip install "uni6d[realsense]"``): the depth is aligned
to the colour image (``rs.align``), K is the colour stream's own intrinsics, and the depth unit is
the device's depth scale. A recorded file (``.bag`` from older SDKs, ``.db3`` from SDK 2.56+)
plays through the same pipeline, not in real time, so no frame is dropped. The wheels of
pyrealsense2 link against the system's ``libusb-1.0``; where it is missing, the copy shipped by
``libusb-package`` is preloaded.

A frame that cannot be used (no depth or no colour in the frameset, mismatched sizes, a depth
that fails the unit rule of :mod:`uni6d.geometry.depth_units` — e.g. no valid pixel, as in the
first framesets of a camera — or a frame the estimator rejects) is skipped and counted, never
fatal: :func:`run_stream` reports the count, and the depth pixels beyond the sensor range that
the frames set to missing (``RGBDFrame.depth_stats``).
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uni6d.geometry.depth_units import check_metres_per_unit
from uni6d.structures import RGBDFrame

__all__ = ["RealSenseStream", "StreamStats", "import_pyrealsense2", "run_stream"]


def import_pyrealsense2():
    """``import pyrealsense2``, preloading ``libusb-package``'s libusb-1.0 when the system lacks one."""
    try:
        import pyrealsense2 as rs

        return rs
    except ImportError as first:
        if "libusb" not in str(first):
            raise ImportError(
                "uni6d live --realsense/--bag needs pyrealsense2: pip install 'uni6d[realsense]'"
            ) from first
    import ctypes
    import glob
    import os

    try:
        import libusb_package
    except ImportError as exc:
        raise ImportError(
            "pyrealsense2 needs libusb-1.0, which is not installed: pip install libusb-package "
            "(or the system's libusb-1.0-0)"
        ) from exc
    libs = glob.glob(os.path.join(os.path.dirname(libusb_package.__file__), "libusb-1.0*.so*"))
    if not libs:
        raise ImportError(
            f"libusb-package has no libusb-1.0 shared library in {os.path.dirname(libusb_package.__file__)}"
        )
    ctypes.CDLL(libs[0], mode=ctypes.RTLD_GLOBAL)
    import pyrealsense2 as rs

    return rs


class RealSenseStream:
    """Frames of a RealSense camera (``serial``, or the first one) or of a recorded file.

    Args:
        path: a recorded ``.bag`` / ``.db3`` file; None for a live camera.
        serial: the camera's serial number (live only; None = any).
        width, height, fps: the requested colour and depth mode (live only).
        timeout_ms: how long to wait for a frameset; a recording ends at the first timeout.
        max_frames: stop after this many framesets (0 = no limit).
    """

    def __init__(
        self,
        path: str | Path | None = None,
        serial: str | None = None,
        width: int = 640,
        height: int = 480,
        fps: int = 30,
        timeout_ms: int = 5000,
        max_frames: int = 0,
    ) -> None:
        if path is not None and not Path(path).is_file():
            raise ValueError(f"--bag {path}: no such file (a RealSense recording, .bag or .db3)")
        self.path = None if path is None else Path(path)
        self.serial, self.width, self.height, self.fps = serial, width, height, fps
        self.timeout_ms, self.max_frames = timeout_ms, max_frames
        self.skipped = 0
        self.last_skip_reason = ""
        self.depth_scale: float | None = None

    def __iter__(self) -> Iterator[RGBDFrame]:
        rs = import_pyrealsense2()
        pipe, cfg = rs.pipeline(), rs.config()
        if self.path is not None:
            cfg.enable_device_from_file(str(self.path), repeat_playback=False)
        else:
            if self.serial:
                cfg.enable_device(self.serial)
            cfg.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
            cfg.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        try:
            profile = pipe.start(cfg)
        except RuntimeError as exc:
            where = f"recording {self.path}" if self.path else f"camera {self.serial or '(any)'}"
            raise ValueError(f"RealSense {where} could not start: {exc}") from exc
        try:
            device = profile.get_device()
            if self.path is not None:
                device.as_playback().set_real_time(False)
            self.depth_scale = check_metres_per_unit(
                device.first_depth_sensor().get_depth_scale(), "the RealSense depth scale (metres per unit)"
            )
            align = rs.align(rs.stream.color)
            n = 0
            while not self.max_frames or n < self.max_frames:
                try:
                    frames = pipe.wait_for_frames(self.timeout_ms)
                except RuntimeError:  # a recording has ended (or the camera stalled)
                    if self.path is not None:
                        break
                    raise
                n += 1
                frame = self._convert(align.process(frames), n)
                if frame is None:
                    self.skipped += 1
                    continue
                yield frame
        finally:
            pipe.stop()

    def _convert(self, frames, n: int) -> RGBDFrame | None:
        depth, color = frames.get_depth_frame(), frames.get_color_frame()
        if not depth or not color:
            return None
        z = np.asanyarray(depth.get_data())
        rgb = np.asanyarray(color.get_data())
        if z.ndim != 2 or rgb.ndim != 3 or rgb.shape[2] != 3 or z.shape != rgb.shape[:2] or rgb.dtype != np.uint8:
            self.last_skip_reason = f"frameset {n}: depth {z.shape} and colour {rgb.shape} {rgb.dtype} do not match"
            return None
        i = color.profile.as_video_stream_profile().intrinsics
        K = np.array([[i.fx, 0.0, i.ppx], [0.0, i.fy, i.ppy], [0.0, 0.0, 1.0]])
        depth_m = z.astype(np.float32) * np.float32(self.depth_scale)
        try:  # the depth unit rule; a camera's first framesets often have no depth yet
            return RGBDFrame(
                rgb=np.ascontiguousarray(rgb), depth_m=depth_m, K=K, frame_id=f"{n:06d}", require_depth=True
            )
        except (ValueError, TypeError) as exc:
            self.last_skip_reason = str(exc)
            return None


@dataclass
class StreamStats:
    """What :func:`run_stream` saw."""

    frames: int = 0
    skipped: int = 0
    poses: int = 0
    seconds: float = 0.0
    frame_ms: list[float] = field(default_factory=list)
    depth_out_of_range_px: int = 0  # depth pixels beyond the sensor range, set to missing (all frames)

    @property
    def fps(self) -> float:
        """Frames per second of the whole loop (estimator and drawing)."""
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    def summary(self) -> str:
        median = f", median {np.median(self.frame_ms):.0f} ms per frame" if self.frame_ms else ""
        far = (
            f", {self.depth_out_of_range_px} depth pixels out of range (missing)" if self.depth_out_of_range_px else ""
        )
        return f"{self.frames} frames, {self.skipped} skipped, {self.poses} poses, {self.fps:.2f} FPS{median}{far}"


def run_stream(
    estimator,
    frames: Iterable[RGBDFrame],
    out_dir: str | Path | None = None,
    models=None,
    names=None,
    show: bool = False,
    progress: bool = True,
) -> StreamStats:
    """Run ``estimator`` frame by frame; write (``out_dir/overlays``) and/or show the overlays.

    A frame the estimator rejects (a ``ValueError`` or ``TypeError`` from its input checks) is
    skipped and counted; so are the frames the source itself skipped (its ``skipped``).
    """
    import cv2
    from tqdm import tqdm

    from uni6d.apps.predict import frame_file_name
    from uni6d.data.image_io import write_png
    from uni6d.evaluation.pose import is_post_processed, method_label
    from uni6d.viz import draw_poses

    stats = StreamStats()
    if show:
        try:
            cv2.namedWindow("uni6d live")
        except cv2.error as exc:
            raise ValueError(
                "--show needs OpenCV with a GUI (opencv-python) and a display; this one cannot open "
                "a window: use --out DIR"
            ) from exc
    out = None if out_dir is None else Path(out_dir)
    start = time.perf_counter()
    for frame in tqdm(frames, desc="live", unit="frame", disable=not progress):
        t0 = time.perf_counter()
        try:
            estimates = estimator.predict(frame.rgb, frame.depth_m, frame.K)
        except (ValueError, TypeError):
            stats.skipped += 1
            continue
        stats.frames += 1
        stats.poses += len(estimates)
        depth_stats = getattr(frame, "depth_stats", None)
        stats.depth_out_of_range_px += depth_stats.n_out_of_range if depth_stats is not None else 0
        if out is not None or show:
            title = method_label(estimator) if is_post_processed(estimator) else ""
            picture = draw_poses(frame.rgb, frame.K, estimates, models or {}, names, title=title)
            if out is not None:
                name = frame_file_name(frame.frame_id) if frame.frame_id else f"{stats.frames:06d}"
                write_png(out / "overlays" / f"{name}.png", picture)
            if show:
                cv2.imshow("uni6d live", cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
                if cv2.waitKey(1) & 0xFF in (ord("q"), 27):
                    break
        stats.frame_ms.append((time.perf_counter() - t0) * 1e3)
    stats.seconds = time.perf_counter() - start
    stats.skipped += int(getattr(frames, "skipped", 0))
    return stats
