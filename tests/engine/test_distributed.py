"""torchrun/DDP: environment, sampler shares, and a real 2-process gloo run against one process."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torch import nn

from uni6d.engine import (
    DistInfo,
    all_gather_objects,
    all_reduce_mean,
    build_sampler,
    init_distributed,
    load_checkpoint,
    unwrap_model,
    wrap_model,
)

HERE = Path(__file__).resolve().parent
SCRIPT = HERE / "ddp_run.py"


def _script_module():
    spec = importlib.util.spec_from_file_location("uni6d_tests_ddp_run", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def no_torchrun_env(monkeypatch):
    for name in ("RANK", "WORLD_SIZE", "LOCAL_RANK"):
        monkeypatch.delenv(name, raising=False)


def test_single_process_without_torchrun(no_torchrun_env):
    info = init_distributed("cpu")
    assert info == DistInfo(rank=0, world_size=1, local_rank=0, device=torch.device("cpu"), is_main=True)
    assert not info.distributed
    model = nn.Linear(2, 2)
    assert wrap_model(model, info) is model and unwrap_model(model) is model
    x = torch.tensor([1.0, 3.0])
    assert all_reduce_mean(x) is x and all_gather_objects({"a": 1}) == [{"a": 1}]


def test_init_distributed_errors(no_torchrun_env, monkeypatch):
    with pytest.raises(ValueError, match="device must be"):
        init_distributed("gpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA is not available"):
            init_distributed("cuda")
    monkeypatch.setenv("WORLD_SIZE", "two")
    with pytest.raises(ValueError, match="WORLD_SIZE must be an integer, got 'two'"):
        init_distributed("cpu")
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "2")
    with pytest.raises(ValueError, match="RANK=2 and WORLD_SIZE=2 are inconsistent"):
        init_distributed("cpu")


def test_only_a_rank_of_several_leaves_without_teardown(no_torchrun_env, monkeypatch):
    """exit_after_process_group ends a torchrun rank (os._exit, checked by the torchrun tests'
    exit codes); a one-rank group, like no group at all, leaves it a no-op."""
    import torch.distributed as dist

    from uni6d.engine.distributed import cleanup, exit_after_process_group, left_process_group

    monkeypatch.setenv("MASTER_ADDR", "127.0.0.1")
    monkeypatch.setenv("MASTER_PORT", str(29400 + os.getpid() % 500))
    dist.init_process_group("gloo", rank=0, world_size=1)
    assert dist.is_initialized()
    cleanup()
    assert not dist.is_initialized() and not left_process_group()
    assert exit_after_process_group(3) is None  # still here


def test_sampler_shares_one_seeded_permutation():
    dataset = list(range(11))
    cpu = torch.device("cpu")
    single = build_sampler(dataset, DistInfo(0, 1, 0, cpu, True), seed=4)
    single.set_epoch(2)
    perm = torch.randperm(11, generator=torch.Generator().manual_seed(4 + 2)).tolist()
    assert list(single) == perm
    shares = []
    for rank in range(2):
        sampler = build_sampler(dataset, DistInfo(rank, 2, rank, cpu, rank == 0), seed=4)
        sampler.set_epoch(2)
        shares.append(list(sampler))
    assert shares == [perm[0:10:2], perm[1:10:2]]  # the odd tail sample is dropped on every rank
    single.set_epoch(3)
    assert list(single) != perm


@pytest.mark.training
def test_two_gloo_processes_match_one_process(tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    for name in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(name, None)
    base = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", str(SCRIPT), str(base)]
    log = tmp_path / "torchrun.log"
    with open(log, "w") as out:  # a file, not a pipe: a stray worker cannot block the read
        proc = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT)
        try:
            proc.wait(timeout=120)
        except subprocess.TimeoutExpired:
            # A hang (e.g. ranks disagreeing on a collective): torchrun's SIGTERM handling stops
            # its workers, which run in sessions of their own.
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            pytest.fail("the 2-process run hung (stopped after 120 s):\n" + log.read_text()[-4000:])
    assert proc.returncode == 0, log.read_text()[-6000:]

    # Only rank 0 wrote: rank 1's folder was never created.
    assert sorted(p.name for p in base.iterdir()) == ["cut", "full", "rank0"]
    assert {p.name for p in (base / "rank0").iterdir()} == {"final.pth", "last.pth", "log.jsonl", "tb"}
    ddp = load_checkpoint(base / "rank0" / "final.pth")
    assert ddp["world_size"] == 2 and len(ddp["rng"]) == 2 and ddp["iteration"] == 8

    # The same global batch in one process gives the same weights and logged (rank-mean) losses.
    script = _script_module()
    model, result = script.train_tiny(tmp_path / "single")
    assert result.bad_steps == 1
    for key, value in model.state_dict().items():
        assert torch.allclose(ddp["model"][key], value, atol=1e-5, rtol=0), key
    initial = script._problem()[0].state_dict()
    assert not torch.allclose(initial["0.weight"], model.state_dict()["0.weight"], atol=1e-3)  # it did train

    def losses(run: Path) -> list[tuple[str, int, object]]:
        records = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
        return [(r["event"], r["iteration"], r["losses"]) for r in records]

    ddp_log, single_log = losses(base / "rank0"), losses(tmp_path / "single")
    # Rank 1 alone saw the NaN at iteration 1; both ranks skipped the step.
    assert [(e, i) for e, i, _ in ddp_log] == [(e, i) for e, i, _ in single_log]
    assert ("bad_step", script.NAN_ITERATION) in [(e, i) for e, i, _ in ddp_log]
    for (_, _, a), (_, _, b) in zip(ddp_log, single_log):
        assert a.keys() == b.keys() == {"loss", "l1"}
        for key in a:
            assert a[key] == b[key] if isinstance(a[key], str) else a[key] == pytest.approx(b[key], abs=1e-5)

    # Killed on both ranks at iteration 5 and resumed from iteration 3: per-rank dropout streams
    # continue exactly, so the weights equal the uninterrupted DDP run.
    full, cut = load_checkpoint(base / "full" / "final.pth"), load_checkpoint(base / "cut" / "final.pth")
    assert load_checkpoint(base / "cut" / "iter_0000003.pth")["iteration"] == 3
    for key, value in full["model"].items():
        assert torch.allclose(cut["model"][key], value, atol=1e-6, rtol=0), key
    resumed = [r["iteration"] for r in map(json.loads, (base / "cut" / "log.jsonl").read_text().splitlines())]
    assert resumed == list(range(8))  # the lines of the lost steps 3 and 4 were dropped on resume
