"""`benchmarks/study/repro.py`, the study's one-command rerun, on the tiny presets: it trains and
evaluates what a selection needs, publishes the kept runs' fp16 weights, records every evaluation
in the store, and resumes from the store alone once its working folder is gone."""

import json
import shutil

import pytest

from conftest import study_script  # tests/conftest.py


@pytest.fixture(scope="module")
def repro():
    with study_script("repro") as module:
        yield module


def test_dependencies_and_stage_order(repro, tmp_path):
    study = repro.Study(tmp_path / "out", tmp_path / "store", tmp_path / "weights")
    names = [r.name for r in repro.select(["v2"])]
    assert names == ["seg_rgbd", "v2", "seg_rgbd_uv"]  # v2's det_uv evaluation needs the UV detector
    stages = [(r.name, None if e is None else e.name) for r, e in repro._stages(repro.select(["v2"]), study)]
    # the det_uv evaluation waits for seg_rgbd_uv's training, and comes right after it
    assert stages == [
        ("seg_rgbd", None),
        ("seg_rgbd", "test"),
        ("v2", None),
        ("v2", "det"),
        ("v2", "gt"),
        ("v2", "far_det"),
        ("seg_rgbd_uv", None),
        ("v2", "det_uv"),
        ("seg_rgbd_uv", "test"),
    ]
    assert study.model("v2") == tmp_path / "weights" / "uni6dv2_lite.pth"
    assert study.model("v2_box") == tmp_path / "out" / "runs" / "v2_box" / "model.pth"
    # Table 9: a share of the sensor-domain frames for both steps, so its own step-1 run gives the
    # detections
    assert [r.name for r in repro.select(["v2_real10"])] == ["seg_rgbd_real10", "v2_real10"]
    stages = [(r.name, None if e is None else e.name) for r, e in repro._stages(repro.select(["uni6d_real1"]), study)]
    assert stages == [
        ("seg_rgbd_real1", None),
        ("seg_rgbd_real1", "test"),
        ("uni6d_real1", None),
        ("uni6d_real1", "det"),
    ]
    with pytest.raises(SystemExit, match="unknown runs"):
        repro.select(["v3"])


def test_study_runs_resumes_from_its_store_and_reports(repro, tiny_data, tmp_path, capsys):
    out, store, weights = tmp_path / "out", tmp_path / "store", tmp_path / "weights"
    # the tiny presets on the session's tiny frames, 4 iterations a run (what is checked here is
    # the study's bookkeeping, not what the networks learn)
    args = [
        "--out",
        str(out),
        "--store",
        str(store),
        "--weights",
        str(weights),
        "--preset",
        "tiny",
        "--data",
        str(tiny_data),
        "--set",
        "optim.max_iters=4",
    ]
    assert repro.main([*args, "--only", "uni6d"]) == 0
    # published fp16 copies for the kept runs; the records of every evaluation in the store
    for name in ("seg_lite.pth", "uni6d_lite.pth"):
        assert (weights / name).stat().st_size > 0
    # published as files that travel: the step-1 file beside it, no training-data path
    import torch

    published = torch.load(weights / "uni6d_lite.pth", map_location="cpu", weights_only=True)
    assert published["config"]["seg_checkpoint"] == "seg_lite.pth" and published["config"]["data"]["path"] == ""
    assert str(tmp_path) not in repr(published["config"]) and published["extra_state"]["objects"]
    seg = json.loads((store / "runs" / "seg_rgbd" / "eval_test" / "seg_results.json").read_text())
    det = json.loads((store / "runs" / "uni6d" / "eval_det" / "results.json").read_text())
    gt = json.loads((store / "runs" / "uni6d" / "eval_gt" / "results.json").read_text())
    assert det["method"] == "uni6d" and gt["oracle"] == "masks" and det["pooled"]["n_instances"] > 0
    assert det["checkpoint"] == str(weights / "uni6d_lite.pth")  # evaluated from the published copy
    assert (store / "runs" / "uni6d" / "config.yaml").is_file() and (store / "runs" / "uni6d" / "log.jsonl").is_file()
    # the working folder is disposable: the store and the weights alone say what is done
    shutil.rmtree(out / "runs")
    capsys.readouterr()
    assert repro.main([*args, "--only", "uni6d", "--list"]) == 0
    listed = capsys.readouterr().out
    assert "seg_rgbd        trained   evals: test " in listed and "uni6d           trained   evals: det, gt " in listed
    assert repro.main([*args, "--only", "uni6d"]) == 0  # nothing left to do: nothing retrained
    assert not (out / "runs").exists()
    report = tmp_path / "results.md"
    assert repro.main([*args, "--report", str(report)]) == 0
    text = report.read_text()
    assert "## Status of the runs" in text and "v2_box          to train" in text  # others are pending
    pooled = det["pooled"]
    row = f"| no denoising (Uni6D) | {pooled['add_s_auc']:.1f} / {pooled['add_or_add_s_auc']:.1f} |"
    assert row in text  # Table 6's first row is the Uni6D run's record
    assert f"| RGB-D | {seg['summary']['miou_mean_of_objects']:.1f} | {seg['summary']['mask_ap']:.1f} |" in text
    # where and how each run trained
    info = json.loads((store / "runs" / "uni6d" / "train.json").read_text())
    assert info["precision"] in ("fp32", "bf16 autocast") and info["seconds"] > 0 and not info["resumed"]
    assert not info["shared_cpu"]  # the only worker
    # how much each run's rotation depends on its input, per object, beside the test set's own spread
    # (on GT boxes every instance has an estimate; the tiny run's own detections may be none)
    for ev in ("det", "gt"):
        spread = json.loads((store / "runs" / "uni6d" / f"eval_{ev}" / "rotation_spread.json").read_text())
        assert set(spread) <= {str(o["obj_id"]) for o in det["per_object"]}
        assert all(0.0 <= v <= 180.0 for v in spread.values())
    assert spread  # GT boxes: every object of the test frames has estimates
    assert "## Do the step-2 networks use their input?" in text and "| test set, GT rotations |" in text
    assert (
        f"| uni6d | the Uni6D baseline (Tables 4, 5, 9) | - | {info['precision']} | {info['cpu']} | "
        f"{info['threads']} |" in text
    )


def test_claims_are_judged_against_the_seed_spread(repro, tmp_path):
    import repro_report

    study = repro.Study(tmp_path / "out", tmp_path / "store", tmp_path / "weights")
    for run, value in (("v2", 80.0), ("v2_seed1", 82.0), ("v2_seed2", 84.0), ("uni6d", 70.0), ("uni6d_seed1", 71.0)):
        record = study.record_dir(run) / "eval_det"
        record.mkdir(parents=True)
        pooled = {"add_s_auc": value, "add_or_add_s_auc": value / 2}
        (record / "results.json").write_text(json.dumps({"pooled": pooled}))
    # pooled variance: (4 * 2 + 0.5 * 1) / 3 degrees of freedom
    assert repro_report.seed_sd(study, "add_s_auc") == pytest.approx((8.5 / 3) ** 0.5)
    assert repro_report.seed_sd(study, "add_or_add_s_auc") == pytest.approx((8.5 / 3) ** 0.5 / 2)
    sd = 0.2  # margin 2 * sqrt(2) * 0.2 = 0.57
    assert [repro_report.verdict(d, sd) for d in (1.0, 0.5, -0.5, -1.0)] == [
        "holds",
        "within noise",
        "within noise",
        "reversed",
    ]
    assert repro_report.verdict(5.0, None) == "no seed spread yet"
    lines = "\n".join(repro_report._claims(study))
    # v2 (80) - uni6d (70) = +10 ADD-S AUC, beyond 2 sqrt(2) 1.68 = 4.8: it holds; the rest are pending
    assert "| Uni6Dv2 beats Uni6D (Table 5) | +10.0 | holds | +5.0 | holds |" in lines
    assert "| the mask helps (Table 5, row 3 vs 2) | pending |" in lines


def test_the_reading_quotes_the_store(repro, tmp_path):
    import repro_report

    study = repro.Study(tmp_path / "out", tmp_path / "store", tmp_path / "weights")

    def record(run, ev, add_s, spread=None):
        folder = study.record_dir(run) / f"eval_{ev}"
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "results.json").write_text(
            json.dumps({"pooled": {"add_s_auc": add_s, "add_or_add_s_auc": add_s / 2}})
        )
        if spread is not None:
            (folder / "rotation_spread.json").write_text(json.dumps(spread))

    # seeds: v2 80, 82 and uni6d 70, 71: sd = sqrt((2 + 0.5) / 2) = 1.118, margin 2 sqrt(2) sd = 3.16
    for run, value in (("v2", 80.0), ("v2_seed1", 82.0), ("uni6d", 70.0), ("uni6d_seed1", 71.0)):
        record(run, "det", value)
    record("v2", "det", 80.0, {"1": 2.0, "2": 66.0})
    record("v2", "far_det", 60.0)
    record("v2_abs", "det", 40.0)
    record("v2_abs", "far_det", 4.0)
    record("v2_box_mask", "det", 78.0, {"1": 0.0, "2": 0.4})
    record("v2_aux_d", "det", 79.0)
    record("v2_real10", "det", 75.0)
    record("uni6d_real10", "det", 70.0)
    text = "\n".join(repro_report._findings(study))
    # translation: 40 / 4 against 80 / 60, both beyond the margin; kept shares 10 % and 75 %
    assert "gives 40.0 ADD-S AUC on the test split and 4.0 on the far split" in text
    assert "against 80.0 and 60.0" in text and "the claim holds near and holds far" in text
    assert "keeps 10 % of its near-split score on the far split, the residual 75 %" in text
    # Table 6 and 7 runs are missing: said, not invented
    assert "- **Table 6.** Pending" in text and "- **Table 7.** Pending" in text
    # Table 8: {D} 79 is +1.0 over none (78) and -1.0 under all three (80), both within 3.16
    assert "{D} scores 79.0 / 39.5 (+1.0 ADD-S AUC against no auxiliary target, within noise; -1.0" in text
    assert "all three: 2-66 degrees, none: 0-0" in text
    assert "Still to run: `v2_aux_dxy`, `v2_aux_dnrm`." in text and "Ordered by" not in text
    # all five rows done: ordered by ADD-S AUC, ours and the paper's (whose {D, XY} and {D, NRM} tie)
    record("v2_aux_dxy", "det", 79.5)
    record("v2_aux_dnrm", "det", 81.0)
    text = "\n".join(repro_report._findings(study))
    assert "ours: none 78.0 < {D} 79.0 < {D, XY} 79.5 < {D, XY, NRM} 80.0 < {D, NRM} 81.0;" in text
    assert "the paper's: {D} 96.51 < none 96.52 < {D, XY} 96.74 = {D, NRM} 96.74 < {D, XY, NRM} 96.77." in text
    assert "The whole span here is 3.0 points, against a margin of 3.16" in text
    # Table 9: one share done, +5.0 beyond the margin
    assert "10 %: 75.0 / 37.5 against 70.0 / 35.0 (+5.0, holds)" in text
    assert "2 seeds of Uni6Dv2 and 2 of Uni6D, 2 degrees of freedom pooled" in text and "3.16 ADD-S AUC" in text
    # chi-square, 2 dof, 90 %: sqrt(2 / 5.991) = 0.58, sqrt(2 / 0.1026) = 4.4
    assert "from 0.58 to 4.4 times the estimate" in text
    # Table 9 along the shares: only once every share of both methods and of step 1 is in
    assert "From 100 % to 0 %" not in text
    for run, value in (("v2_real1", 79.0), ("v2_real0", 75.0), ("uni6d_real1", 71.5), ("uni6d_real0", 69.0)):
        record(run, "det", value)
    for run, ap in (("seg_rgbd", 65.0), ("seg_rgbd_real10", 65.8), ("seg_rgbd_real1", 64.9)):
        (study.record_dir(run) / "eval_test").mkdir(parents=True)
        (study.record_dir(run) / "eval_test" / "seg_results.json").write_text(json.dumps({"summary": {"mask_ap": ap}}))
    assert "From 100 % to 0 %" not in "\n".join(repro_report._findings(study))  # step 1 at 0 % missing
    (study.record_dir("seg_rgbd_real0") / "eval_test").mkdir(parents=True)
    (study.record_dir("seg_rgbd_real0") / "eval_test" / "seg_results.json").write_text(
        json.dumps({"summary": {"mask_ap": 65.4}})
    )
    text = "\n".join(repro_report._findings(study))
    # v2 80 -> 75 (-5.0, beyond 3.16), uni6d 70 -> 69 (-1.0); paper: 95.18 - 73.52 = 21.7, 96.77 - 93.63 = 3.1
    assert (
        "From 100 % to 0 % Uni6Dv2 changes by -5.0 ADD-S AUC and Uni6D by -1.0 (all four shares: 75.0-80.0 and "
        "69.0-71.5; step 1 64.9-65.8 mask AP), Uni6Dv2 beyond the margin (3.16); the paper's Uni6D loses 21.7 "
        "points from 100 % to 0 % and its Uni6Dv2 3.1."
    ) in text
    assert "Why, we think" not in text
    record("v2_real0", "det", 78.0)  # -2.0: neither moves, and the reading says why we think so
    text = "\n".join(repro_report._findings(study))
    assert "Uni6Dv2 changes by -2.0 ADD-S AUC" in text and "both within noise (margin 3.16)" in text
    assert "Why, we think" in text


def test_rotation_spread_is_the_median_angle_from_the_mean_rotation(repro, tmp_path):
    import numpy as np
    import repro_report

    from uni6d.data.bop import BopResult, write_bop_results
    from uni6d.geometry.rotations import axis_angle_to_matrix

    def about_z(deg):
        return axis_angle_to_matrix(np.array([0.0, 0.0, np.radians(deg)]))

    # object 1: 0-40 degrees about z, mean 20: distances 20, 10, 0, 10, 20; object 2: one rotation
    rows = [
        BopResult(0, k, 1, 1.0, about_z(deg), np.array([0.0, 0.0, 0.5]), 0.1)
        for k, deg in enumerate((0, 10, 20, 30, 40))
    ]
    rows += [BopResult(0, k, 2, 1.0, about_z(75), np.array([0.0, 0.0, 0.5]), 0.1) for k in range(5)]
    csv = write_bop_results(tmp_path / "uni6dv2_data-test.csv", rows)
    spread = repro_report.rotation_spread(repro_report.estimate_rotations(csv))
    assert spread == pytest.approx({1: 10.0, 2: 0.0}, abs=1e-6)
    # rotations spread about two axes: +-30 degrees about x and about y around a common rotation
    base = about_z(50)
    turns = [axis_angle_to_matrix(np.radians(a) * np.array(axis)) for a in (30, -30) for axis in ((1, 0, 0), (0, 1, 0))]
    spread = repro_report.rotation_spread({3: [base @ turn for turn in turns]})
    assert spread[3] == pytest.approx(30.0, abs=1e-6)


def test_a_resumed_run_is_timed_over_all_its_parts(repro, tmp_path):
    import repro_report

    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text("optim:\n  batch_size: 4\n")
    # steps 0-19 at 2 images/s (40 s), 20-39 at 1 image/s (80 s), 40-59 at 4 images/s (20 s); a bad step in between
    lines = [
        {"event": "train", "iteration": 19, "images_per_s": 2.0},
        {"event": "bad_step", "iteration": 25},
        {"event": "train", "iteration": 39, "images_per_s": 1.0},
        {"event": "train", "iteration": 59, "images_per_s": 4.0},
    ]
    (run / "log.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
    assert repro_report.logged_seconds(run) == pytest.approx(140.0)

    class Store:
        def record_dir(self, name):
            return tmp_path / name

    info = {"seconds": 1200.0, "resumed": True}
    assert repro_report._train_minutes(Store(), "run", info) == "2 (resumed; last part 20)"
    assert repro_report._train_minutes(Store(), "run", {**info, "resumed": False}) == "20"
    (run / "config.yaml").write_text("optim: {}\n")  # no batch size: the last part, said so
    assert repro_report._train_minutes(Store(), "run", info) == "20 (resumed: the last part only)"


def test_workers_share_a_study_through_locks(repro, tmp_path, capsys):
    """A run another live worker holds is left to it; a lock whose process is gone is taken over."""
    import os
    import subprocess

    study = repro.Study(tmp_path / "out", tmp_path / "store", tmp_path / "weights", "tiny")
    # step 1 done (its weights and its record exist), so only uni6d's stages remain
    study.weights.mkdir()
    study.model("seg_rgbd").write_bytes(b"x")
    (study.record_dir("seg_rgbd") / "eval_test").mkdir(parents=True)
    (study.record_dir("seg_rgbd") / "eval_test" / "seg_results.json").write_text("{}")
    assert study.claim("uni6d") and study.claim("uni6d")  # ours, and ours again
    assert (study.out / "locks" / "uni6d").read_text() == f"{os.getpid()} {repro._started(os.getpid())}"
    parent = os.getppid()
    (study.out / "locks" / "uni6d").write_text(f"{parent} {repro._started(parent)}")  # another live process's
    assert not study.claim("uni6d")
    (study.out / "locks" / "uni6d").write_text(str(parent))  # as older locks were written: pid only
    assert not study.claim("uni6d")
    # the same pid, but a process started at another time: the holder died and its pid was reused
    (study.out / "locks" / "uni6d").write_text(f"{parent} {int(repro._started(parent)) + 1}")
    assert study.claim("uni6d")
    (study.out / "locks" / "uni6d").write_text(f"{parent} {repro._started(parent)}")
    data = tmp_path / "data"
    (data / "train_pbr").mkdir(parents=True)
    args = [
        "--out",
        str(study.out),
        "--store",
        str(study.store),
        "--weights",
        str(study.weights),
        "--preset",
        "tiny",
        "--data",
        str(data),
        "--only",
        "uni6d",
    ]
    assert repro.main(args) == 0
    printed = capsys.readouterr().out
    assert "3 stages left to other workers: uni6d train, uni6d eval det, uni6d eval gt" in printed
    assert not study.trained("uni6d") and not (study.out / "runs" / "uni6d").exists()
    gone = subprocess.Popen(["true"])
    gone.wait()
    (study.out / "locks" / "uni6d").write_text(str(gone.pid))  # its process has exited: stale
    assert study.claim("uni6d")
    assert (study.out / "locks" / "uni6d").read_text().split()[0] == str(os.getpid())
    study.release("uni6d")
    assert not (study.out / "locks" / "uni6d").exists()


def test_recorded_runs_are_not_retrained_once_their_models_are_gone(repro, tmp_path):
    """A finished run that is not kept (its model lived in the lost working folder) is done
    when its records are in the store; a step-1 run is trained again only while a run still to
    do needs it."""
    study = repro.Study(tmp_path / "out", tmp_path / "store", tmp_path / "weights")

    def record(run: str, ev: str, name: str = "results.json") -> None:
        path = tmp_path / "store" / "runs" / run / f"eval_{ev}" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("{}")

    (tmp_path / "weights").mkdir()
    (tmp_path / "weights" / "seg_lite.pth").write_bytes(b"kept")  # seg_rgbd is trained
    record("seg_rgbd", "test", "seg_results.json")
    record("v2_box", "det")
    record("v2_box", "gt")
    stages = lambda names: [(r.name, e and e.name) for r, e in repro._stages(repro.select(names), study)]  # noqa: E731
    assert stages(["v2_box"]) == []  # recorded: nothing to train, nothing to evaluate
    assert "v2_box          recorded " in repro._list(repro.select(["v2_box"]), study)
    (tmp_path / "store" / "runs" / "v2_box" / "eval_gt" / "results.json").unlink()
    assert stages(["v2_box"]) == [("v2_box", None), ("v2_box", "gt")]  # an evaluation is missing: retrain
    # Table 9: the step-1 run's own evaluation is stored, but its step-2 runs still need its model
    record("seg_rgbd_real10", "test", "seg_results.json")
    assert stages(["v2_real10"]) == [("seg_rgbd_real10", None), ("v2_real10", None), ("v2_real10", "det")]
    record("v2_real10", "det")
    assert stages(["v2_real10"]) == []  # both recorded: neither is needed
    assert stages(["v2_real10", "uni6d_real10"]) == [
        ("seg_rgbd_real10", None),
        ("uni6d_real10", None),
        ("uni6d_real10", "det"),
    ]


def test_the_hard_domain_study_reads_and_trains_on_the_hard_splits(repro, tmp_path):
    from uni6d.config import PoseConfig, SegConfig, load_config

    sensor = repro.Study(tmp_path / "out", tmp_path / "store", tmp_path / "weights")
    hard = repro.Study(tmp_path / "out", tmp_path / "store", tmp_path / "weights", domain="hard")
    assert sensor.domain_overrides() == [] and sensor.split("test_far") == "test_far"
    assert [hard.split(s) for s in ("test", "test_far")] == ["test_hard", "test_far_hard"]
    for cls, step in ((SegConfig, "seg"), (PoseConfig, "pose")):
        cfg = load_config(cls, step, "tiny", ["data.real_share=0.1", *hard.domain_overrides()])
        assert (cfg.data.real_split, cfg.data.real_share, cfg.data.val_split) == ("train_real_hard", 0.1, "test_hard")
    # the same runs; the Table-9 step-2 runs also on GT masks (step 2's own gap)
    runs = {r.name: r for r in repro.domain_runs("hard")}
    assert list(runs) == [r.name for r in repro.RUNS] and repro.domain_runs("sensor") == repro.RUNS
    assert [e.name for e in runs["v2_real0"].evals] == ["det", "gt"]
    assert runs["seg_rgbd_real0"].evals == repro._by_name()["seg_rgbd_real0"].evals
    assert runs["v2"] == repro._by_name()["v2"]
    selected = repro.select(["uni6d_real0"], repro.domain_runs("hard"))
    stages = [(r.name, None if e is None else e.name) for r, e in repro._stages(selected, hard)]
    assert stages[-2:] == [("uni6d_real0", "det"), ("uni6d_real0", "gt")]
    with pytest.raises(SystemExit, match="domain"):
        repro.domain_runs("real")


def test_the_hard_domain_study_refuses_data_without_its_splits(repro, tiny_data, tmp_path):
    with pytest.raises(SystemExit, match="no train_real_hard, test_hard, test_far_hard split.*lite_hard"):
        repro.main(["--out", str(tmp_path / "out"), "--data", str(tiny_data), "--domain", "hard", "--preset", "tiny"])


def _record(adds: float, add_s: float, re_deg: dict[str, float]) -> dict:
    per = [{"obj_id": k + 1, "name": n, "median_re_or_re_sym_deg": v} for k, (n, v) in enumerate(re_deg.items())]
    return {"pooled": {"add_s_auc": adds, "add_or_add_s_auc": add_s}, "per_object": per}


def _put(store, run, ev, record):
    folder = store / "runs" / run / f"eval_{ev}"
    folder.mkdir(parents=True, exist_ok=True)
    name = "seg_results.json" if run.startswith("seg") else "results.json"
    (folder / name).write_text(json.dumps(record))


def test_the_hard_report_reads_the_gap_against_the_goal_and_the_spread(tmp_path):
    with study_script("repro_report") as report:
        with study_script("repro") as repro:
            hard = repro.Study(tmp_path / "out", tmp_path / "hard", tmp_path / "w", domain="hard")
        sensor = tmp_path / "sensor"
        res = {"duck": 25.0, "mug": 60.0, "bunny": 14.0}
        # the hard study: Uni6Dv2 loses 30 points through the pipeline from 100 % to 0 %, Uni6D 20;
        # on GT masks both within a point
        for run, det, gt in (
            ("v2", 70.0, 89.0),
            ("v2_real0", 40.0, 88.6),
            ("uni6d", 72.0, 88.0),
            ("uni6d_real0", 52.0, 87.5),
        ):
            _put(hard.store, run, "det", _record(det, det - 20, res))
            _put(hard.store, run, "gt", _record(gt, gt - 20, res))
        _put(hard.store, "seg_rgbd", "test", {"summary": {"mask_ap": 50.0}})
        # the sensor study's seeds give the spread (the hard study has none yet): sd 0.2
        for run, value in (
            ("v2", 83.3),
            ("v2_seed1", 83.5),
            ("v2_seed2", 83.1),
            ("uni6d", 83.2),
            ("uni6d_seed1", 83.4),
            ("uni6d_seed2", 83.0),
        ):
            _put(sensor, run, "det", _record(value, 64.0, res))
        first = repro.Study(tmp_path / "out", sensor, tmp_path / "w")
        path = report.write_hard_report(hard, tmp_path / "hard.md", first)
        text = path.read_text()
    assert (
        "| 100 % | 70.0 / 50.0 | 72.0 / 52.0 | 89.0 / 69.0 | 88.0 / 68.0 | 50.0 | 83.3 / 64.0; 83.2 / 64.0 | 96.77 / 91.51; 95.18 / 88.83 |"
        in text
    )
    assert (
        "| 0 % | 40.0 / 20.0 | 52.0 / 32.0 | 88.6 / 68.6 | 87.5 / 67.5 | pending | pending; pending | 93.63 / 84.19; 73.52 / 54.71 |"
        in text
    )
    assert "seed sd 0.20 ADD-S AUC, from the sensor study's seeds" in text
    assert (
        "Uni6Dv2, based on DT: -30.0 ADD-S AUC from 100 % to 0 % hard frames (holds as a loss; the goal, a loss of at least 10 points: meets it)"
        in text
    )
    assert (
        "Uni6Dv2, based on GT: -0.4 ADD-S AUC" in text
        and "(within noise as a loss; the goal, a loss of at least 10 points: misses it)" in text
    )
    # Uni6Dv2 loses 10 more than Uni6D: beyond the margin of 4 sd = 0.80, so the paper's claim is reversed
    assert (
        "Uni6Dv2 loses more than Uni6D by 10.0 points" in text and '"Uni6Dv2 loses less": reversed (margin 0.80' in text
    )
    assert "| v2_real0 | 25 / 60 / 14 | 25 / 60 / 14 |" in text and "| v2_real10 | pending | pending |" in text


def test_repro_report_of_the_hard_domain_is_the_hard_report(repro, tmp_path, capsys):
    out = tmp_path / "hard.md"
    assert repro.main(["--out", str(tmp_path / "o"), "--domain", "hard", "--report", str(out)]) == 0
    text = out.read_text()
    assert text.startswith("# The hard domain: Table 9 rerun") and "## Status of the runs" in text
    assert "The gap: pending" in text and "| 100 % | pending |" in text
    # beside the first study's committed records
    assert "| 100 % | pending | pending | pending | pending | pending | 83.3 /" in text
