"""Bad inputs at every entry point (issue 21): one table per kind of input, one line per case.

Entry points: ``uni6d predict`` and ``uni6d live`` on frame files, ``PoseEstimator.predict``,
``uni6d data check``, ``uni6d train --set``, and checkpoint loading (``load_checkpoint`` and the
``--checkpoint`` / ``--seg-checkpoint`` flags of predict, live and evaluate).

A row is ``row(id, make, *expect)``: ``make`` builds the bad input under ``tmp_path`` (the
builders below are shared by the rows), ``expect`` are substrings of the ONE error line, where
``{tmp}`` stands for ``tmp_path`` (so the line must name the file or the flag), and no
``expect`` means a positive control that must succeed. Every CLI case also asserts a non-zero
exit, no traceback, one line on stderr (fd level: OpenCV / libpng noise counts) and no partial
output in ``--out``. A defect that stands is ``xfail="what is wrong"`` (strict: the fix shows).
Adding a case is one line in a table.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import subprocess
import sys
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np
import pytest
import torch

from uni6d.apps.cli import main
from uni6d.engine.checkpoint import load_checkpoint

from conftest import reference_path  # tests/conftest.py

WEIGHTS = Path(__file__).resolve().parents[1] / "weights"
SEG, POSE = WEIGHTS / "seg_lite.pth", WEIGHTS / "uni6dv2_lite.pth"

H, W = 48, 64
K = np.array([[60.0, 0.0, 31.5], [0.0, 60.0, 23.5], [0.0, 0.0, 1.0]])
RGB = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
DEPTH_MM = np.full((H, W), 700, np.uint16)  # 0.7 m as a 16-bit PNG in millimetres
DEPTH_M = np.full((H, W), 0.7, np.float32)

# the files the frame builders write (placeholders of the expected error text)
RGB_FILE, DEPTH_FILE, CAMERA_FILE = "{tmp}/in/rgb/000000.png", "{tmp}/in/depth/000000.png", "{tmp}/in/camera.json"
CKPT_FILE = "{tmp}/ckpt/bad.pth"


class Row(NamedTuple):
    id: str
    make: Callable  # builds the input (frame files, arrays, a checkpoint, argv) under tmp_path
    expect: tuple[str, ...]  # substrings of the one error line ({tmp} = tmp_path); () = must succeed
    xfail: dict[str, str]  # entry point ("*" = all) -> the defect, while it stands


def row(id: str, make: Callable, *expect: str, xfail: str | dict[str, str] | None = None) -> Row:
    return Row(id, make, expect, {"*": xfail} if isinstance(xfail, str) else dict(xfail or {}))


def params(entry: str, rows: list[Row], to_case: Callable = lambda make: make) -> list:
    """pytest params ``(entry, make, expect)`` of ``rows`` for one entry point."""
    out = []
    for r in rows:
        reason = r.xfail.get(entry) or r.xfail.get("*")
        marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
        out.append(pytest.param(entry, to_case(r.make), r.expect, id=f"{entry}:{r.id}", marks=marks))
    return out


# ---------------------------------------------------------------- frame files (predict, live)
def _write(path: Path, content) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif isinstance(content, str):
        path.write_text(content)
    elif isinstance(content, dict):
        path.write_text(json.dumps(content))
    else:
        assert cv2.imwrite(str(path), content)


def frames(rgb=RGB, depth=DEPTH_MM, camera=None, scale: str | None = None, *edits: Callable) -> Callable:
    """A builder of ``--rgb DIR --depth DIR --camera FILE [--depth-scale S]`` with one frame
    ``000000.png``: arrays are written as PNG, bytes / str as they are, a dict as JSON;
    each ``edit(root)`` then spoils the files (cut, delete, add)."""

    def make(tmp: Path) -> list[str]:
        root = tmp / "in"
        _write(root / "rgb" / "000000.png", rgb)
        _write(root / "depth" / "000000.png", depth)
        _write(root / "camera.json", {"K": K.tolist()} if camera is None else camera)
        for edit in edits:
            edit(root)
        args = ["--rgb", str(root / "rgb"), "--depth", str(root / "depth"), "--camera", str(root / "camera.json")]
        return args + ([f"--depth-scale={scale}"] if scale is not None else [])

    return make


def edits(*edit: Callable) -> Callable:
    """A valid frame, then spoiled by ``edit``."""
    return frames(RGB, DEPTH_MM, None, None, *edit)


def cut(name: str, end: int) -> Callable:
    """Keep the bytes [:end] of ``name`` (e.g. -20: cut in the last chunk, 40: in the header)."""
    return lambda root: (root / name).write_bytes((root / name).read_bytes()[:end])


def drop(name: str) -> Callable:
    return lambda root: shutil.rmtree(root / name) if (root / name).is_dir() else (root / name).unlink()


def add(name: str, content) -> Callable:
    return lambda root: _write(root / name, content)


def _png_bytes(image: np.ndarray) -> bytes:
    return cv2.imencode(".png", image)[1].tobytes()


def _with(array: np.ndarray, index, value) -> np.ndarray:
    out = array.copy()
    out[index] = value
    return out


KCAM = K.tolist()
FRAME_ROWS = [
    row("valid-frame", frames()),  # positive control
    row("rgb-grey-png", frames(rgb=RGB[:, :, 0])),  # read_rgb: grey is replicated to 3 channels
    row("rgb-4-channel-png", frames(rgb=np.dstack([RGB, RGB[:, :, :1]]))),  # alpha dropped
    row("depth-one-saturated-pixel", frames(depth=_with(DEPTH_MM, (5, 5), 65535))),  # the median rule keeps it
    row("rgb-tiny-4x4", frames(rgb=RGB[:4, :4], depth=DEPTH_MM[:4, :4])),  # no size limit: no poses, no error
    row("rgb-missing", edits(drop("rgb")), "--rgb {tmp}/in/rgb", "no such file"),
    row("rgb-folder-empty", edits(drop("rgb/000000.png")), "--rgb {tmp}/in/rgb", "no .png"),
    row("depth-missing", edits(drop("depth")), "--depth {tmp}/in/depth", "no such file"),
    row("depth-unpaired", edits(add("rgb/000001.png", RGB)), "--depth {tmp}/in/depth", "000001.png"),
    row("camera-missing", edits(drop("camera.json")), CAMERA_FILE),
    row("rgb-truncated-png", edits(cut("rgb/000000.png", -20)), RGB_FILE, "truncated"),
    row("depth-png-cut-in-header", edits(cut("depth/000000.png", 40)), DEPTH_FILE, "truncated"),
    row("rgb-random-bytes", frames(rgb=np.random.default_rng(1).bytes(3000)), RGB_FILE, "not an image"),
    row("rgb-empty-file", frames(rgb=b""), RGB_FILE, "not an image"),
    row(
        "second-frame-truncated",
        edits(add("rgb/000001.png", RGB), add("depth/000001.png", DEPTH_MM), cut("depth/000001.png", -20)),
        "{tmp}/in/depth/000001.png",
        "truncated",
    ),
    row("rgb-depth-size-mismatch", frames(depth=DEPTH_MM[:40]), DEPTH_FILE, "(40, 64)"),
    row("depth-8-bit-png", frames(depth=np.full((H, W), 70, np.uint8)), DEPTH_FILE, "16-bit"),
    row("depth-3-channel-png", frames(depth=np.dstack([DEPTH_MM] * 3)), DEPTH_FILE, "single-channel"),
    row("depth-all-zero", frames(depth=np.zeros((H, W), np.uint16)), DEPTH_FILE, "no valid pixel"),
    row("depth-all-saturated", frames(depth=np.full((H, W), 65535, np.uint16)), DEPTH_FILE, "millimetres"),
    row("depth-scale-0", frames(scale="0"), "--depth-scale", "> 0"),
    row("depth-scale-negative", frames(scale="-1"), "--depth-scale", "> 0"),
    row("depth-scale-nan", frames(scale="nan"), "--depth-scale", "> 0"),
    row("depth-scale-1000x-too-large", frames(scale="1"), DEPTH_FILE, "millimetres", "--depth-scale"),
    row("depth-scale-1000x-too-small", frames(scale="1e-6"), DEPTH_FILE, "implausibly small", "--depth-scale"),
    row(
        "metres-stored-as-uint16",
        frames(depth=np.tile(np.uint16([0, 1, 2, 1]), (H, W // 4))),
        DEPTH_FILE,
        "implausibly small",
        "--depth-scale",
    ),
    row(
        "camera-singular-K", frames(camera={"K": [[60, 60, 31.5], [60, 60, 23.5], [0, 0, 1]]}), CAMERA_FILE, "singular"
    ),
    row("camera-string-in-K", frames(camera={"K": [[60, 0, "a"], [0, 60, 23.5], [0, 0, 1]]}), CAMERA_FILE, "numbers"),
    row("camera-missing-key", frames(camera={"fx": 60, "fy": 60, "cx": 31.5}), CAMERA_FILE, "fx, fy, cx, cy"),
    row("camera-nan", frames(camera='{"fx": NaN, "fy": 60, "cx": 31.5, "cy": 23.5}'), CAMERA_FILE, "finite"),
    row("camera-6-numbers", frames(camera={"K": KCAM[:2]}), CAMERA_FILE, "9 numbers"),
    row("camera-zero-focal", frames(camera={"fx": 0, "fy": 60, "cx": 31.5, "cy": 23.5}), CAMERA_FILE, "focal"),
    row("camera-last-row", frames(camera={"K": [*KCAM[:2], [0, 1, 1]]}), CAMERA_FILE, "last row"),
    row("camera-not-json", frames(camera="fx=60 fy=60"), CAMERA_FILE, "JSON"),
    row("camera-json-list", frames(camera="[60, 60, 31.5, 23.5]"), CAMERA_FILE, "'K'"),
]


# ---------------------------------------------------------------- checkpoints
class _RunsCode:
    """Unpickling this runs ``touch marker``: what a malicious checkpoint does."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def checkpoint(write: Callable[[Path, Path], None]) -> Callable:
    """A builder of ``{tmp}/ckpt/bad.pth``: ``write(path, tmp)``; ``{tmp}/pwned`` must never appear."""

    def make(tmp: Path) -> Path:
        path = tmp / "ckpt" / "bad.pth"
        path.parent.mkdir(parents=True, exist_ok=True)
        write(path, tmp)
        return path

    return make


def _zip_not_torch(path: Path, tmp: Path) -> None:
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("notes.txt", "hello")


CHECKPOINT_ROWS = [
    row("missing", checkpoint(lambda p, t: None), CKPT_FILE),
    row(
        "text-file", checkpoint(lambda p, t: p.write_text("not weights\n")), CKPT_FILE, "not a uni6d checkpoint", "text"
    ),
    row("empty-file", checkpoint(lambda p, t: p.write_bytes(b"")), CKPT_FILE, "not a uni6d checkpoint", "empty"),
    row(
        "random-bytes",
        checkpoint(lambda p, t: p.write_bytes(np.random.default_rng(2).bytes(5000))),
        CKPT_FILE,
        "not a uni6d checkpoint",
    ),
    row("png-renamed", checkpoint(lambda p, t: p.write_bytes(_png_bytes(RGB))), CKPT_FILE, "PNG"),
    row(
        "truncated-1000-bytes", checkpoint(lambda p, t: p.write_bytes(SEG.read_bytes()[:1000])), CKPT_FILE, "truncated"
    ),
    row(
        "truncated-half",
        checkpoint(lambda p, t: p.write_bytes(SEG.read_bytes()[: SEG.stat().st_size // 2])),
        CKPT_FILE,
        "truncated",
    ),
    row("zip-not-torch", checkpoint(_zip_not_torch), CKPT_FILE, "truncated or corrupt"),
    row("not-a-dict", checkpoint(lambda p, t: torch.save([1, 2], p)), CKPT_FILE, "list"),
    row(
        "pickle-runs-code",
        checkpoint(lambda p, t: torch.save({"model": _RunsCode(t / "pwned")}, p)),
        CKPT_FILE,
        "refused",
        "run Python code",
    ),
    row(
        "raw-pickle-runs-code",
        checkpoint(lambda p, t: p.write_bytes(pickle.dumps(_RunsCode(t / "pwned"), 2))),
        CKPT_FILE,
        "refused",
        "run Python code",
    ),
]

# well-formed files that are the wrong checkpoint for a step-2 flag (predict, live)
WRONG_KIND_ROWS = [
    row("state-dict-only", checkpoint(lambda p, t: torch.save({"w": torch.zeros(2)}, p)), CKPT_FILE, "step-2"),
    row("step-1-checkpoint", lambda tmp: SEG, str(SEG), "not a step-2"),
]


# ---------------------------------------------------------------- CLI: every row as argv
def _predict(make):
    return lambda tmp: ["predict", "--checkpoint", str(POSE), *make(tmp), "--out", str(tmp / "out")]


def _live(make):
    return lambda tmp: ["live", "--checkpoint", str(POSE), *make(tmp), "--out", str(tmp / "out")]


def _with_checkpoint(command: str, flag: str):
    def to_case(make):
        def argv(tmp: Path) -> list[str]:
            bad = str(make(tmp))
            files = frames()(tmp)
            if command == "evaluate":
                return ["evaluate", "--step", "pose", "--checkpoint", bad, "--out", str(tmp / "out")]
            pose = [] if flag == "--checkpoint" else ["--checkpoint", str(POSE)]
            return [command, *pose, flag, bad, *files, "--out", str(tmp / "out")]

        return argv

    return to_case


def train(*args: str) -> Callable:
    return lambda tmp: ["train", "--step", "pose", "--config", "tiny", "--out", str(tmp / "out"), *args]


TRAIN_ROWS = [
    row("max-iters-negative", train("--set", "optim.max_iters=-5"), "--set optim.max_iters=-5", ">= 0"),
    row("batch-size-0", train("--set", "optim.batch_size=0"), "--set optim.batch_size=0", ">= 1"),
    row("lr-negative", train("--set", "optim.lr=-1"), "--set optim.lr=-1", "> 0"),
    row("lr-not-a-number", train("--set", "optim.lr=abc"), "--set optim.lr=abc", "number"),
    row("unknown-key", train("--set", "no.such=1"), "--set no.such=1", "unknown key"),
    row("misspelt-key", train("--set", "optim.lrr=0.1"), "--set optim.lrr=0.1", "optim.lr'"),
    row("no-equals", train("--set", "optim"), "--set optim", "key.sub=value"),
    row(
        "seg-checkpoint-text",
        lambda tmp: train("--seg-checkpoint", str(checkpoint(lambda p, t: p.write_text("not weights\n"))(tmp)))(tmp),
        "--seg-checkpoint",
        CKPT_FILE,
        "not a uni6d checkpoint",
    ),
]


def data_check(make: Callable) -> Callable:
    return lambda tmp: ["data", "check", str(make(tmp))]


def folder(*files: str) -> Callable:
    """A builder of ``{tmp}/ds`` holding these (empty) files."""

    def make(tmp: Path) -> Path:
        (tmp / "ds").mkdir()
        for name in files:
            _write(tmp / "ds" / name, "")
        return tmp / "ds"

    return make


def bop(edit: Callable[[Path], None]) -> Callable:
    """A builder of a copy of the reference BOP mini dataset at ``{tmp}/ds``, ``edit(scene)`` spoiling it."""

    def make(tmp: Path) -> Path:
        shutil.copytree(reference_path("bop_mini"), tmp / "ds")
        edit(tmp / "ds" / "test" / "000001")
        return tmp / "ds"

    return make


def _depth_scale(scene: Path, frame: str, value: float) -> None:
    cam = json.loads((scene / "scene_camera.json").read_text())
    cam[frame]["depth_scale"] = value
    (scene / "scene_camera.json").write_text(json.dumps(cam))


SCENE = "{tmp}/ds/test/000001"
DATA_ROWS = [
    row("valid-dataset", bop(lambda scene: None)),  # positive control
    row("missing-folder", lambda tmp: tmp / "nope", "{tmp}/nope", "not found"),
    row("empty-folder", folder(), "{tmp}/ds", "not a dataset folder"),
    row("not-a-dataset", folder("readme.txt", "a.png"), "{tmp}/ds", "not a dataset folder"),
    row("a-file", lambda tmp: _write(tmp / "x.json", "{}") or tmp / "x.json", "{tmp}/x.json"),
    row("rgb-truncated", bop(cut("rgb/000002.png", 2000)), SCENE + "/rgb/000002.png", "truncated"),
    row("depth-missing", bop(drop("depth/000003.png")), SCENE, "depth/000003", "not found"),
    row(
        "depth-scale-1000x-too-large",
        bop(lambda s: _depth_scale(s, "1", 1000.0)),
        SCENE + "/depth/000001.png",
        "millimetres",
        "depth_scale",
    ),
    row(
        "depth-scale-1000x-too-small",
        bop(lambda s: _depth_scale(s, "1", 1e-6)),
        SCENE + "/depth/000001.png",
        "implausibly small",
        "depth_scale",
    ),
    row(
        "depth-all-zero",
        bop(add("depth/000004.png", np.zeros((480, 640), np.uint16))),
        SCENE + "/depth/000004.png",
        "no valid pixel",
    ),
    row("scene-camera-not-json", bop(add("scene_camera.json", "{oops")), SCENE + "/scene_camera.json"),
]

CLI_CASES = [
    *params("predict", FRAME_ROWS, _predict),
    *params("live", FRAME_ROWS, _live),
    *[
        p
        for cmd in ("predict", "live")
        for p in params(cmd, CHECKPOINT_ROWS + WRONG_KIND_ROWS, _with_checkpoint(cmd, "--checkpoint"))
    ],
    *params("evaluate", CHECKPOINT_ROWS, _with_checkpoint("evaluate", "--checkpoint")),
    *params("predict --seg-checkpoint", CHECKPOINT_ROWS, _with_checkpoint("predict", "--seg-checkpoint")),
    *params("train", TRAIN_ROWS),
    *params("data check", DATA_ROWS, data_check),
]


class _TrainingStarted(Exception):
    pass


def _refuse_training(*args, **kwargs):
    raise _TrainingStarted("the command went on to train (and generate data) instead of refusing the input")


@pytest.fixture(scope="module")
def loaded_once():
    """The published weights are loaded once for the whole module (the loaders memoised for
    weights/ only; every other file goes through the real loaders)."""
    from uni6d.inference import estimator as estimator_module
    from uni6d.inference import pose as pose_task
    from uni6d.inference import seg as seg_task

    cache: dict = {}

    def memo(real):
        def load(path, device="cpu"):
            if Path(path).resolve().parent != WEIGHTS:
                return real(path, device)
            key = (real.__name__, str(Path(path).resolve()), str(device))
            if key not in cache:
                cache[key] = real(path, device)
            return cache[key]

        return load

    with pytest.MonkeyPatch.context() as mp:
        for module in (pose_task, estimator_module):
            mp.setattr(module, "load_pose_checkpoint", memo(pose_task.load_pose_checkpoint))
        for module in (seg_task, estimator_module):
            mp.setattr(module, "load_seg_checkpoint", memo(seg_task.load_seg_checkpoint))
        yield cache


def _expected(expect: tuple[str, ...], tmp: Path) -> list[str]:
    return [e.replace("{tmp}", str(tmp)) for e in expect]


def _error_lines(entry: str, out: str, err: str) -> list[str]:
    if entry == "data check":  # the report is the output; its errors are its ERROR lines
        return [line.strip() for line in out.splitlines() if line.strip().startswith("ERROR")]
    return err.strip().splitlines()


@pytest.mark.parametrize("entry, make, expect", CLI_CASES)
def test_cli_refuses_bad_input_in_one_line(entry, make, expect, tmp_path, capfd, monkeypatch, loaded_once):
    from uni6d.engine import pose_task, seg_task

    monkeypatch.setattr(pose_task, "run_pose_training", _refuse_training)
    monkeypatch.setattr(seg_task, "run_seg_training", _refuse_training)
    argv = make(tmp_path)
    capfd.readouterr()  # what building the input printed
    rc = main(argv)
    out, err = capfd.readouterr()
    assert "Traceback" not in out + err
    assert not (tmp_path / "pwned").exists(), "a checkpoint ran code when loaded"
    if not expect:  # a positive control
        assert rc == 0, err
        assert err == ""
        if entry == "predict":
            record = json.loads((tmp_path / "out" / "predictions.json").read_text())
            assert record["n_frames"] == 1 and sorted(p.name for p in (tmp_path / "out").iterdir()) == [
                "overlays",
                "predictions.json",
            ]
        if entry == "live":
            assert [p.name for p in (tmp_path / "out" / "overlays").iterdir()] == ["000000.png"]
        if entry == "data check":
            assert out.strip().endswith("OK")
        return
    assert rc == (1 if entry == "data check" else 2), (out, err)
    lines = _error_lines(entry, out, err)
    assert len(lines) == 1, lines
    prefix = "ERROR" if entry == "data check" else f"uni6d {entry.split()[0]}: error: "
    assert lines[0].startswith(prefix), lines[0]
    for text in _expected(expect, tmp_path):
        assert text in lines[0], f"{text!r} not in {lines[0]!r}"
    if entry == "data check":
        assert err == ""
    else:
        assert out == ""
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir()), "partial output left"


def test_no_opencv_or_libpng_line_reaches_stderr_of_the_process(tmp_path):
    # cut inside the last chunk: libpng itself writes "libpng error: ..." to fd 2 unless silenced
    args = edits(cut("depth/000000.png", -20))(tmp_path)
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "uni6d",
            "predict",
            "--checkpoint",
            str(POSE),
            *args,
            "--out",
            str(tmp_path / "out"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert run.returncode == 2 and run.stdout == ""
    depth = tmp_path / "in" / "depth" / "000000.png"
    assert run.stderr.splitlines() == [
        f"uni6d predict: error: cannot decode depth image {depth}: the file is truncated or not an image"
    ]
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------- checkpoint loading (the API)
@pytest.mark.parametrize("entry, make, expect", params("load_checkpoint", CHECKPOINT_ROWS))
def test_load_checkpoint_refuses_in_one_line_naming_the_file(entry, make, expect, tmp_path):
    path = make(tmp_path)
    with pytest.raises((ValueError, OSError)) as info:
        load_checkpoint(path)
    message = str(info.value)
    assert "\n" not in message
    for text in _expected(expect, tmp_path):
        assert text in message
    assert not (tmp_path / "pwned").exists(), "a checkpoint ran code when loaded"


def test_the_code_running_checkpoints_do_run_code_when_unpickled(tmp_path):
    # the control of the two "runs-code" rows: loaded without weights_only, they do create the marker
    for name, unpickle in (
        ("pickle-runs-code", lambda p: torch.load(p, weights_only=False)),
        ("raw-pickle-runs-code", lambda p: pickle.loads(p.read_bytes())),
    ):
        make = next(r.make for r in CHECKPOINT_ROWS if r.id == name)
        unpickle(make(tmp_path))
        assert (tmp_path / "pwned").exists(), name
        (tmp_path / "pwned").unlink()


def test_a_valid_train_command_reaches_the_training_stub(tmp_path, monkeypatch):
    # the control of TRAIN_ROWS: they run with the training replaced, so a value the CLI fails to
    # refuse shows as _TrainingStarted (in seconds, not a training run)
    from uni6d.engine import pose_task

    monkeypatch.setattr(pose_task, "run_pose_training", _refuse_training)
    with pytest.raises(_TrainingStarted):
        main(train("--set", "optim.max_iters=1")(tmp_path))


# ---------------------------------------------------------------- PoseEstimator.predict
def arrays(rgb=RGB, depth_m=DEPTH_M, K=K) -> Callable:
    return lambda: (rgb, depth_m, K)


K_SINGULAR = np.array([[60.0, 60.0, 31.5], [60.0, 60.0, 23.5], [0.0, 0.0, 1.0]])
API_ROWS = [
    row("valid-frame", arrays()),  # positive control
    row("rgb-tiny-4x4", arrays(rgb=RGB[:4, :4], depth_m=DEPTH_M[:4, :4])),  # no size limit
    row("depth-float64", arrays(depth_m=DEPTH_M.astype(np.float64))),  # "float metres"
    row("depth-one-saturated-pixel", arrays(depth_m=_with(DEPTH_M, (5, 5), 65.535))),
    row("rgb-uint16", arrays(rgb=RGB.astype(np.uint16) * 257), "rgb", "uint8"),
    row("rgb-float-0-1", arrays(rgb=RGB / 255.0), "rgb", "uint8"),
    row("rgb-2d-grey", arrays(rgb=RGB[:, :, 0]), "rgb", "(H, W, 3)"),
    row("rgb-4-channel", arrays(rgb=np.dstack([RGB, RGB[:, :, :1]])), "rgb", "(H, W, 3)"),
    row("rgb-list", arrays(rgb=RGB.tolist()), "rgb", "list"),
    row("depth-uint16", arrays(depth_m=DEPTH_MM), "depth_m", "uint16"),
    row("depth-millimetres-as-float", arrays(depth_m=DEPTH_MM.astype(np.float32)), "depth_m", "millimetres"),
    row("depth-1000x-too-small", arrays(depth_m=DEPTH_M / 1000), "depth_m", "small"),
    row("depth-all-zero", arrays(depth_m=np.zeros((H, W), np.float32)), "depth_m", "no valid pixel"),
    row("depth-all-nan", arrays(depth_m=np.full((H, W), np.nan, np.float32)), "depth_m"),
    row("depth-negative", arrays(depth_m=-DEPTH_M), "depth_m"),
    row("depth-size-mismatch", arrays(depth_m=DEPTH_M[:40]), "depth_m", "(40, 64)"),
    row("depth-empty", arrays(rgb=RGB[:0, :0], depth_m=DEPTH_M[:0, :0]), "depth_m"),
    row("K-singular", arrays(K=K_SINGULAR), "K", "singular"),
    row("K-string", arrays(K=[[60, 0, "a"], [0, 60, 23.5], [0, 0, 1]]), "K", "numeric"),
    row("K-nan", arrays(K=np.where(np.eye(3) > 0, np.nan, K)), "K", "nan"),
    row("K-2x3", arrays(K=K[:2]), "K", "(2, 3)"),
    row("K-zeros", arrays(K=np.zeros((3, 3))), "K"),
]


@pytest.fixture(scope="module")
def estimator(loaded_once):
    from uni6d.inference.estimator import PoseEstimator

    return PoseEstimator.from_checkpoints(SEG, POSE)


@pytest.mark.parametrize("entry, make, expect", params("PoseEstimator.predict", API_ROWS))
def test_estimator_refuses_bad_arrays_naming_the_argument(entry, make, expect, estimator):
    rgb, depth_m, K_ = make()
    if not expect:  # a positive control
        poses = estimator.predict(rgb, depth_m, K_)
        assert isinstance(poses, list) and all(np.isfinite(p.t_m2c).all() for p in poses)
        return
    with pytest.raises((ValueError, TypeError)) as info:
        estimator.predict(rgb, depth_m, K_)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{expect[0]} ") or f" {expect[0]} " in message, message  # names the argument
    for text in expect[1:]:
        assert text in message, f"{text!r} not in {message!r}"


def test_predict_counts_the_pixels_the_depth_rule_made_missing(tmp_path, capfd, loaded_once):
    # two saturated pixels (65.535 m): the frame is used, and predictions.json says what was cut
    depth = _with(_with(DEPTH_MM, (5, 5), 65535), (7, 9), 65535)
    argv = ["predict", "--checkpoint", str(POSE), *frames(depth=depth)(tmp_path), "--out", str(tmp_path / "out")]
    assert main(argv) == 0, capfd.readouterr().err
    stats = json.loads((tmp_path / "out" / "predictions.json").read_text())["frames"][0]["depth"]
    assert stats["out_of_range_px"] == 2 and stats["nonfinite_px"] == 0
    assert stats["valid_px"] == int((DEPTH_MM > 0).sum()) - 2
    assert stats["median_m"] == pytest.approx(float(np.median(DEPTH_MM[DEPTH_MM > 0])) / 1000, rel=0.02)
