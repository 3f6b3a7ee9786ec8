import json

from uni6d.apps.cli import main


def test_geometry_demo_writes_its_outputs(tmp_path, capsys):
    out = tmp_path / "demo"
    assert (
        main(["demo", "--geometry", "--out", str(out), "--size", "240", "320", "--estimates", "30", "--seed", "3"]) == 0
    )
    printed = capsys.readouterr().out
    assert "ADD-S AUC" in printed and "simulated" in printed
    for name in ("inputs.png", "accuracy.png", "results.md", "summary.json"):
        assert (out / name).stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    pre = summary["preprocessing"]
    assert len(pre["channels"]) == 27
    assert pre["holes_filled_fraction"] > 0.9
    assert pre["fill_error_mm_median"] < 20.0
    assert pre["normal_error_deg_median"] < 10.0  # 7 deg here: the normalSpeed fit has no perspective term
    rows = {r["name"]: r for r in summary["evaluation"]["rows"]}
    assert rows["ALL"]["n_instances"] == 60
    # a spin about the can's axis is free for ADD-S but costs ADD centimetres
    assert summary["evaluation"]["add_of_a_pure_spin_mm_median"] > 10.0
    assert all(0.0 < rows[n]["add_s_auc"] <= 100.0 for n in ("can_blue", "can_yellow"))


def test_geometry_demo_bad_size_is_a_clean_error(tmp_path, capsys):
    assert main(["demo", "--geometry", "--out", str(tmp_path), "--size", "10", "10"]) == 2
    err = capsys.readouterr().err
    assert "at least 64x64" in err and "Traceback" not in err


# --- errors: one line that names the file or flag, nothing left behind --------------------------
import subprocess  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402
from types import SimpleNamespace  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

WEIGHTS = Path(__file__).resolve().parents[1] / "weights"


def _frames(root: Path, sizes, truncate: str | None = None) -> list[str]:
    """--rgb/--depth/--camera arguments for frames of these (rgb, depth) sizes."""
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    rng = np.random.default_rng(0)
    for k, (rgb_size, depth_size) in enumerate(sizes):
        cv2.imwrite(str(root / "rgb" / f"{k:06d}.png"), rng.integers(0, 255, (*rgb_size, 3), dtype=np.uint8))
        cv2.imwrite(str(root / "depth" / f"{k:06d}.png"), np.full(depth_size, 700, np.uint16))
    if truncate:  # e.g. "rgb/000000.png:-20": cut the file's last 20 bytes
        name, cut = truncate.split(":")
        data = (root / name).read_bytes()
        (root / name).write_bytes(data[: int(cut)])
    (root / "camera.json").write_text(json.dumps({"fx": 60.0, "fy": 60.0, "cx": 31.5, "cy": 23.5}))
    return ["--rgb", str(root / "rgb"), "--depth", str(root / "depth"), "--camera", str(root / "camera.json")]


def test_predict_checks_every_input_before_loading_anything(tmp_path, capsys):
    files = _frames(tmp_path / "in", [((48, 64), (48, 64)), ((48, 64), (48, 64)), ((48, 64), (40, 64))])
    not_a_checkpoint = tmp_path / "notes.pth"
    not_a_checkpoint.write_text("not weights\n")
    out = tmp_path / "pred"
    assert main(["predict", "--checkpoint", str(not_a_checkpoint), *files, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err == (
        f"uni6d predict: error: {tmp_path / 'in' / 'depth' / '000002.png'}: depth is (40, 64), the rgb "
        "000002.png is (48, 64)\n"
    )
    assert not out.exists()
    (tmp_path / "in" / "depth" / "000002.png").unlink()
    cv2.imwrite(str(tmp_path / "in" / "depth" / "000002.png"), np.full((48, 64), 700, np.uint16))
    assert main(["predict", "--checkpoint", str(not_a_checkpoint), *files, "--out", str(out)]) == 2
    assert capsys.readouterr().err == (
        f"uni6d predict: error: {not_a_checkpoint}: not a uni6d checkpoint (expected a torch .pth file written by "
        "uni6d train, got text ('not weights'...))\n"
    )
    assert not out.exists()


def test_missing_files_are_named_by_their_flags(tmp_path, capsys):
    files = _frames(tmp_path / "in", [((48, 64), (48, 64))])
    for flags, message in (
        (["--checkpoint", str(tmp_path / "nope.pth")], f"--checkpoint {tmp_path / 'nope.pth'}: no such file"),
        (
            ["--checkpoint", str(WEIGHTS / "uni6dv2_lite.pth"), "--seg-checkpoint", str(tmp_path / "seg.pth")],
            f"--seg-checkpoint {tmp_path / 'seg.pth'}: no such file",
        ),
        (
            ["--checkpoint", str(WEIGHTS / "uni6dv2_lite.pth"), "--models", str(tmp_path / "models")],
            f"--models {tmp_path / 'models'}: no such folder",
        ),
    ):
        assert main(["predict", *flags, *files, "--out", str(tmp_path / "o")]) == 2
        assert capsys.readouterr().err == f"uni6d predict: error: {message}\n"
    assert main(["evaluate", "--step", "seg", "--checkpoint", str(tmp_path / "nope.pth"), "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err == f"uni6d evaluate: error: --checkpoint {tmp_path / 'nope.pth'}: no such file\n"
    assert not (tmp_path / "o").exists()


def test_a_truncated_png_gives_one_line_and_no_opencv_or_libpng_noise(tmp_path):
    # cut inside the last chunk: libpng itself prints "libpng error: ..." to the process's stderr
    files = _frames(tmp_path / "in", [((48, 64), (48, 64))], truncate="rgb/000000.png:-20")
    not_a_checkpoint = tmp_path / "x.pth"
    not_a_checkpoint.write_text("x")
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "uni6d",
            "predict",
            "--checkpoint",
            str(not_a_checkpoint),
            *files,
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 2 and run.stdout == ""
    assert run.stderr.splitlines() == [
        f"uni6d predict: error: cannot decode colour image {tmp_path / 'in' / 'rgb' / '000000.png'}: the file is "
        "truncated or not an image"
    ]
    assert not (tmp_path / "o").exists()


def test_a_png_cut_in_its_header_prints_no_opencv_warning(tmp_path, capfd):
    # cut after 40 bytes: OpenCV logs "[ WARN:0@...] ... PNG input buffer is incomplete" and an ERROR line
    files = _frames(tmp_path / "in", [((48, 64), (48, 64))], truncate="depth/000000.png:40")
    (tmp_path / "x.pth").write_text("x")
    assert main(["predict", "--checkpoint", str(tmp_path / "x.pth"), *files, "--out", str(tmp_path / "o")]) == 2
    err = capfd.readouterr().err
    assert err.splitlines() == [
        f"uni6d predict: error: cannot decode depth image {tmp_path / 'in' / 'depth' / '000000.png'}: the file is "
        "truncated or not an image"
    ]


def test_train_refuses_bad_values_before_it_generates_anything(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--step", "seg", "--config", "tiny", "--out", str(out), "--set", "train.log_every=0"]) == 2
    assert capsys.readouterr().err == (
        "uni6d train: error: --set train.log_every=0: train.log_every must be an integer >= 1, got 0\n"
    )
    assert main(["train", "--step", "pose", "--config", "tiny", "--out", str(out), "--set", "optim.max_iters=-5"]) == 2
    assert "--set optim.max_iters=-5: optim.max_iters must be an integer >= 0" in capsys.readouterr().err
    assert main(["train", "--step", "seg", "--config", "tiny", "--out", str(out), "--resume"]) == 2
    assert capsys.readouterr().err == (
        f"uni6d train: error: --resume: {out} holds no last.pth to continue from; run without --resume to start it\n"
    )
    assert main(["train", "--step", "seg", "--config", "tiny", "--out", str(out), "--data", str(tmp_path / "d")]) == 2
    assert f"--data {tmp_path / 'd'}: no such file or folder" in capsys.readouterr().err
    assert not out.exists()
    out.mkdir()
    (out / "last.pth").write_bytes(b"")
    assert main(["train", "--step", "seg", "--config", "tiny", "--out", str(out)]) == 2
    assert "already holds a run (last.pth): add --resume to continue it" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["last.pth"]


def test_overlays_without_models_say_so_once(tmp_path, capsys):
    from uni6d.apps.cli import _overlay_models
    from uni6d.engine.checkpoint import read_checkpoint_objects, save_checkpoint

    args = SimpleNamespace(models=None, command="predict")

    def loaded(path):  # what load_pose_checkpoint gives the overlays: the objects the file carries
        return SimpleNamespace(
            cfg=SimpleNamespace(data=SimpleNamespace(path="", train_split="train_pbr")),
            objects=read_checkpoint_objects(path),
        )

    bare = save_checkpoint(tmp_path / "bare.pth", {"extra_state": {"task": "pose"}})
    assert _overlay_models(args, str(bare), loaded(bare), {}, {}) == ({}, {})
    err = capsys.readouterr().err.splitlines()
    assert err == [
        f"uni6d predict: warning: the overlays show labels only, without model points, boxes or axes: "
        f"{bare} carries no object models and records no training data; pass --models DIR (a BOP models "
        "folder)"
    ]
    published = WEIGHTS / "uni6dv2_lite.pth"
    models, names = _overlay_models(args, str(published), loaded(published), {}, {})
    assert sorted(models) == [1, 2, 3, 4, 5, 6, 7] and names[1] == "can" and names[6] == "ring"
    assert capsys.readouterr().err == ""  # the published weights carry their objects: no warning


def test_evaluate_without_data_says_the_checkpoint_records_none(tmp_path, capsys):
    from uni6d.engine.checkpoint import save_checkpoint

    for step, name in (("pose", "uni6dv2_lite.pth"), ("seg", "seg_lite.pth")):
        args = ["evaluate", "--step", step, "--checkpoint", str(WEIGHTS / name), "--out", str(tmp_path / "e")]
        assert main(args) == 2
        assert capsys.readouterr().err == (
            f"uni6d evaluate: error: {WEIGHTS / name} records no dataset (published "
            "weights carry none): give --data PATH\n"
        )
    moved = save_checkpoint(tmp_path / "run" / "final.pth", {"config": {"data": {"path": "/gone/data"}}})
    assert main(["evaluate", "--step", "seg", "--checkpoint", str(moved), "--out", str(tmp_path / "e")]) == 2
    assert capsys.readouterr().err == (
        f"uni6d evaluate: error: {moved}: its config's data.path '/gone/data' does not exist; pass --data\n"
    )
    assert not (tmp_path / "e").exists()


def test_rotation_from_parses_on_its_commands_and_abc_needs_an_abc_head(tmp_path, capsys):
    from uni6d.apps.cli import build_parser
    from uni6d.engine.checkpoint import load_checkpoint, save_checkpoint
    from uni6d.inference.estimator import ROTATION_SOURCES

    parser = build_parser()
    common = {"evaluate": ["--step", "pose", "--out", "o"], "predict": ["--out", "o"], "live": ["--out", "o"]}
    for command, rest in common.items():
        args = parser.parse_args([command, "--checkpoint", "c.pth", *rest, "--rotation-from", "abc"])
        assert args.rotation_from == "abc"
        assert parser.parse_args([command, "--checkpoint", "c.pth", *rest]).rotation_from == "rt"
    assert ROTATION_SOURCES == ("rt", "abc")  # the flag's choices
    # a network trained without its abc head: the published weights with the head taken out
    state = load_checkpoint(WEIGHTS / "uni6dv2_lite.pth")
    state["config"]["model"]["abc"] = False
    state["model"] = {k: v for k, v in state["model"].items() if not k.startswith("abc_head.")}
    no_abc = save_checkpoint(tmp_path / "no_abc.pth", state)
    files = _frames(tmp_path / "in", [((48, 64), (48, 64))])
    seg = ["--seg-checkpoint", str(WEIGHTS / "seg_lite.pth")]
    out = tmp_path / "pred"
    cmd = ["predict", "--checkpoint", str(no_abc), *seg, *files, "--out", str(out), "--rotation-from", "abc"]
    assert main(cmd) == 2
    assert capsys.readouterr().err == (
        f"uni6d predict: error: --rotation-from abc needs a network with an abc head; {no_abc} (uni6dv2) has "
        "none (trained with model.abc: false): use --rotation-from rt\n"
    )
    assert not out.exists()
