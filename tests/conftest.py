"""Fixtures shared by the whole suite, built once per test run.

The tiny generated dataset and the networks trained on it for a few steps are what most
end-to-end tests read (train, evaluate, predict, export, ONNX, live). Building them once per
session (once per pytest-xdist worker) instead of once per module saves about two minutes of the
suite on 2 CPU cores. They are
read-only by convention: a test that changes a run copies it first (``shutil.copytree``).

Tests that train to a measured quality (overfitting, probes) carry the ``training`` marker;
``make test-threads`` runs them under 1 and 2 threads and under the AVX2 kernels, since their
outcome is where a machine's kernels and thread count show (see the Makefile).

The reference data (the outputs of bop_toolkit, FFB6D, normalSpeed, ... and the mini datasets)
lives in ``shared/reference`` beside the repository clone, not in it: a test that needs it asks
for the ``reference`` fixture or calls :func:`reference_path` (module level: :data:`REFERENCE`,
:func:`requires_reference`), and is skipped, with one reason, where it is absent.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import sys
from pathlib import Path

import pytest

# `make test` runs the suite in one process per core (pytest-xdist, ``-n auto --dist loadfile``).
# Each worker gets its share of the cores for PyTorch's, OpenMP's and MKL's threads (and the
# processes its tests start inherit it), so the workers do not oversubscribe the machine; a
# thread count set by the caller (``make test-threads``) is kept.
_WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
if _WORKERS > 1 and "OMP_NUM_THREADS" not in os.environ:
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = str(max(1, (os.cpu_count() or 1) // _WORKERS))

STUDY_SCRIPTS = Path(__file__).resolve().parents[1] / "benchmarks" / "study"


@contextlib.contextmanager
def study_script(name: str):
    """The script ``benchmarks/study/NAME.py`` imported as a module, its folder on ``sys.path``
    meanwhile (so that it, and the test, import its neighbours such as ``repro_report``)."""
    sys.path.insert(0, str(STUDY_SCRIPTS))
    try:
        yield importlib.import_module(name)
    finally:
        sys.path.remove(str(STUDY_SCRIPTS))


# a tiny network that still has every part (fast on one core); the same parts as the `tiny`
# presets, narrower
SMALL_POSE = [
    "model.fpn_channels=16",
    "model.roi_size=7",
    "model.rt_conv_channels=16",
    "model.rt_fc_channels=64",
    "model.abc_head_channels=16",
    "detector.fpn_channels=16",
    "detector.representation_size=32",
    "detector.mask_head_channels=16",
    "detector.rpn_batch_size=32",
    "detector.box_batch_size=32",
    "instance.short_sides=[64]",
    "instance.test_short_side=64",
    "instance.max_long=96",
    "loss.n_points=100",
]
# the XYZ rotation branch's pre-training (uni6d train --step xyz) at its smallest: 16 px views,
# two stages, 3 views per epoch of 8
SMALL_XYZ = [
    "model.rotation=xyz_branch",
    "model.xyz_size=16",
    "model.xyz_channels=[8,16]",
    "model.xyz_fc_channels=32",
    "xyz_pretrain.max_iters=6",
    "xyz_pretrain.batch_size=8",
    "xyz_pretrain.views_per_epoch=24",
    "xyz_pretrain.eval_views=14",
    "xyz_pretrain.warmup=2",
    "xyz_pretrain.num_workers=0",
    "render.sensor_noise=false",
    "instance.short_sides=[32]",
    "instance.max_long=48",
    "train.checkpoint_every=3",
    "train.device=cpu",
    "loss.n_points=50",
]
SMALL_SEG = [
    "model.fpn_channels=16",
    "model.representation_size=32",
    "model.mask_head_channels=16",
    "model.rpn_batch_size=32",
    "model.box_batch_size=32",
]


# the reference data: shared/reference beside the repository clone (tests/ -> repo -> its parent)
REFERENCE = Path(__file__).resolve().parents[1].parent / "shared" / "reference"


def reference_missing(path: Path) -> str:
    """The one reason a test is skipped for: reference data that is not there."""
    return f"reference data not found: {path} (expected shared/reference beside the repository clone)"


def reference_path(*parts: str | Path) -> Path:
    """``REFERENCE / parts`` (a path already under it passes as is); skips the calling test when
    it does not exist."""
    path = REFERENCE.joinpath(*parts)
    if not path.exists():
        pytest.skip(reference_missing(path))
    return path


def requires_reference(*parts: str) -> pytest.MarkDecorator:
    """A ``skipif`` mark (e.g. a module's ``pytestmark``) for tests that read these entries of
    the reference folder."""
    missing = [REFERENCE / p for p in parts if not (REFERENCE / p).exists()]
    return pytest.mark.skipif(bool(missing), reason=reference_missing(missing[0]) if missing else "")


@pytest.fixture(scope="session")
def reference() -> Path:
    """The reference folder, ``shared/reference``; the test is skipped where it is absent."""
    return reference_path()


def sets(overrides: list[str]) -> list[str]:
    """``["a=1", "b=2"]`` -> ``["--set", "a=1", "--set", "b=2"]``."""
    return [a for o in overrides for a in ("--set", o)]


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory) -> Path:
    """The `tiny` synthetic dataset (seed 0), generated once per test run."""
    from uni6d.synth.generate import generate_dataset, synth_preset

    root = tmp_path_factory.mktemp("tiny_data")
    generate_dataset(root, synth_preset("tiny", seed=0), workers=1, progress=False)
    return root


@pytest.fixture(scope="session")
def tiny_runs(tiny_data, tmp_path_factory) -> dict[str, Path]:
    """Run folders of step 1 (``seg``), Uni6Dv2 (``uni6dv2``, on that step 1) and Uni6D
    (``uni6d``), each trained for 4 iterations on :func:`tiny_data` (checkpoints every 2) with the
    narrow networks of ``SMALL_SEG`` / ``SMALL_POSE``. Each folder has ``final.pth``,
    ``last.pth``, ``config.yaml`` and ``log.jsonl``."""
    from uni6d.apps.cli import main

    root = tmp_path_factory.mktemp("tiny_runs")
    common = [
        "--config",
        "tiny",
        "--data",
        str(tiny_data),
        "--set",
        "optim.max_iters=4",
        "--set",
        "train.checkpoint_every=2",
        "--set",
        "train.keep_checkpoints=false",  # last.pth and final.pth only: the suite's disk
    ]
    runs = {name: root / name for name in ("seg", "uni6dv2", "uni6d")}
    assert main(["train", "--step", "seg", *common, *sets(SMALL_SEG), "--out", str(runs["seg"])]) == 0
    for method in ("uni6dv2", "uni6d"):
        seg = ["--set", f"seg_checkpoint={runs['seg'] / 'final.pth'}"] if method == "uni6dv2" else []
        assert (
            main(
                [
                    "train",
                    "--step",
                    "pose",
                    "--method",
                    method,
                    *common,
                    *sets(SMALL_POSE),
                    *seg,
                    "--out",
                    str(runs[method]),
                ]
            )
            == 0
        )
    return runs
