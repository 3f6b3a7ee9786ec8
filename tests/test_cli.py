import json

from uni6d.cli import main


def test_geometry_demo_writes_its_outputs(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--geometry", "--out", str(out), "--size", "240", "320", "--estimates", "30", "--seed", "3"]) == 0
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
