"""`uni6d demo --quick`: the whole pipeline end to end on generated tiny frames (the CI demo)."""

import json

import cv2

from uni6d.cli import main


def test_quick_demo_trains_evaluates_and_draws(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "quick demo" in printed and "ADD-S AUC" in printed
    for name in ("seg/final.pth", "pose/final.pth", "report/tables.md", "report/results.json", "report/curves.png",
                 "report/predictions.json", "report/overlays_grid.png"):  # fmt: skip
        assert (out / name).stat().st_size > 0, name
    record = json.loads((out / "report" / "results.json").read_text())
    assert record["method"] == "uni6dv2" and record["oracle"] == "none" and record["pooled"]["n_instances"] > 0
    grid = cv2.imread(str(out / "report" / "overlays_grid.png"))
    assert grid.shape[0] >= 480 and grid.shape[1] >= 3 * 640  # 320x240 frames drawn at 2x, 3 per row
    # a second run reuses the trained steps and the report agrees
    assert main(["demo", "--quick", "--out", str(out)]) == 0
    assert json.loads((out / "report" / "results.json").read_text())["pooled"] == record["pooled"]


def test_demo_checkpoints_need_quick(tmp_path, capsys):
    assert main(["demo", "--checkpoints", "a.pth", "b.pth", "--out", str(tmp_path)]) == 2
    assert "--checkpoints goes with --quick" in capsys.readouterr().err
