"""The training loop and its schedule: convergence, logs, checkpoints, exact resume, NaN steps."""

from __future__ import annotations

import dataclasses
import importlib
import json
import random
import warnings
from collections import namedtuple
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from uni6d.config import OptimConfig, TrainConfig, from_dict, to_dict
from uni6d.engine import (
    StepContext,
    build_optimizer,
    build_scheduler,
    load_checkpoint,
    lr_at,
    move_to_device,
    read_checkpoint_config,
    read_log,
    schedule_iterations,
    train,
)

CPU = TrainConfig(seed=0, device="cpu", log_every=1)


def _records(out_dir: Path, event: str) -> list[dict]:
    lines = (out_dir / "log.jsonl").read_text().splitlines()
    return [r for r in map(json.loads, lines) if r["event"] == event]


def test_read_log_keeps_the_records_in_order_and_skips_a_torn_last_line(tmp_path):
    log = tmp_path / "log.jsonl"
    log.write_text(
        '{"event": "train", "iteration": 0}\n{"event": "eval", "iteration": 1}\n'
        '{"event": "train", "iteration": 1}\n[1, 2]\n{"event": "train", "itera'
    )
    assert [(r["event"], r["iteration"]) for r in read_log(tmp_path)] == [("train", 0), ("eval", 1), ("train", 1)]
    assert [r["iteration"] for r in read_log(log, "train")] == [0, 1]
    assert read_log(log, "bad_step") == []
    with pytest.raises(FileNotFoundError, match="elsewhere: no training log"):
        read_log(tmp_path / "elsewhere")


def _regression(n: int = 32) -> torch.utils.data.TensorDataset:
    g = torch.Generator().manual_seed(0)
    x = torch.randn(n, 3, generator=g)
    y = x @ torch.tensor([1.0, -2.0, 0.5]) + 0.3
    return torch.utils.data.TensorDataset(x, y)


def _mse(model: nn.Module, batch, ctx: StepContext) -> dict[str, torch.Tensor]:
    x, y = batch
    return {"mse": ((model(x).squeeze(-1) - y) ** 2).mean()}


# --- schedule -------------------------------------------------------------------------------


def test_lr_at_epoch_mode_hand_values():
    cfg = OptimConfig(lr=0.005, warmup=4, warmup_factor=0.001, milestones=(15, 25, 35), gamma=0.1, epochs=40)
    ipe = 10  # warm-up 40 iterations, milestones at iterations 150, 250, 350
    assert schedule_iterations(cfg, ipe) == (400, 40, (150, 250, 350))
    assert lr_at(0, cfg, ipe) == pytest.approx(0.005 * 0.001)
    assert lr_at(20, cfg, ipe) == pytest.approx(0.005 * (0.001 + 0.999 * 20 / 40))
    assert lr_at(39, cfg, ipe) == pytest.approx(0.005 * (0.001 + 0.999 * 39 / 40))
    assert lr_at(40, cfg, ipe) == pytest.approx(0.005)
    assert lr_at(149, cfg, ipe) == pytest.approx(0.005)
    assert lr_at(150, cfg, ipe) == pytest.approx(0.0005)
    assert lr_at(249, cfg, ipe) == pytest.approx(0.0005)
    assert lr_at(250, cfg, ipe) == pytest.approx(0.00005)
    assert lr_at(350, cfg, ipe) == pytest.approx(0.000005)
    assert lr_at(399, cfg, ipe) == pytest.approx(0.000005)


def test_lr_at_iteration_mode_hand_values():
    cfg = OptimConfig(lr=0.02, max_iters=100, warmup=10, warmup_factor=0.1, milestones=(30, 60), gamma=0.5)
    assert schedule_iterations(cfg, 7) == (100, 10, (30, 60))  # iters_per_epoch plays no part
    assert lr_at(0, cfg, 7) == pytest.approx(0.02 * 0.1)
    assert lr_at(5, cfg, 7) == pytest.approx(0.02 * (0.1 + 0.9 * 0.5))
    assert lr_at(10, cfg, 7) == pytest.approx(0.02)
    assert lr_at(29, cfg, 7) == pytest.approx(0.02)
    assert lr_at(30, cfg, 7) == pytest.approx(0.01)
    assert lr_at(60, cfg, 7) == pytest.approx(0.005)
    no_warmup = OptimConfig(lr=0.02, max_iters=100, warmup=0, milestones=(30,))
    assert lr_at(0, no_warmup, 1) == pytest.approx(0.02)


def test_scheduler_steps_follow_lr_at():
    cfg = OptimConfig(lr=0.1, warmup=2, warmup_factor=0.25, milestones=(3, 4), gamma=0.1, epochs=5)
    model = nn.Linear(2, 1)
    optimizer = build_optimizer(model, cfg)
    scheduler = build_scheduler(optimizer, cfg, iters_per_epoch=3)
    seen = []
    for _ in range(15):
        seen.append([g["lr"] for g in optimizer.param_groups])
        optimizer.step()
        scheduler.step()
    expected = [lr_at(i, cfg, 3) for i in range(15)]
    assert [lrs[0] for lrs in seen] == pytest.approx(expected)
    assert all(lrs[0] == lrs[1] for lrs in seen)  # both parameter groups follow the schedule
    assert expected[8] == pytest.approx(0.1) and expected[9] == pytest.approx(0.01)


def test_schedule_errors():
    with pytest.raises(ValueError, match="iteration"):
        lr_at(-1, OptimConfig(), 10)
    with pytest.raises(ValueError, match="iters_per_epoch"):
        schedule_iterations(OptimConfig(), 0)
    with pytest.raises(TypeError, match="optim_cfg"):
        schedule_iterations({"lr": 0.1}, 10)


def test_build_optimizer_param_groups():
    model = nn.Sequential(nn.Conv2d(3, 4, 3), nn.BatchNorm2d(4), nn.Conv2d(4, 2, 1, bias=False))
    model[2].weight.requires_grad_(False)
    cfg = OptimConfig(lr=0.01, momentum=0.8, weight_decay=1e-3)
    optimizer = build_optimizer(model, cfg)
    decay, no_decay = optimizer.param_groups
    assert decay["weight_decay"] == 1e-3 and no_decay["weight_decay"] == 0.0
    assert [p.shape for p in decay["params"]] == [model[0].weight.shape]  # the frozen weight is left out
    assert {id(p) for p in no_decay["params"]} == {id(model[0].bias), id(model[1].weight), id(model[1].bias)}
    assert decay["momentum"] == 0.8 and decay["lr"] == 0.01
    (single,) = build_optimizer(model, cfg, decay_norm_and_bias=True).param_groups
    assert single["weight_decay"] == 1e-3 and len(single["params"]) == 4
    adamw = build_optimizer(model, OptimConfig(optimizer="adamw", lr=0.002, weight_decay=1e-3))
    assert isinstance(adamw, torch.optim.AdamW)
    assert [g["weight_decay"] for g in adamw.param_groups] == [1e-3, 0.0] and adamw.param_groups[0]["lr"] == 0.002
    model.requires_grad_(False)
    with pytest.raises(ValueError, match="no trainable parameter"):
        build_optimizer(model, cfg)


def test_backbone_lr_factor_slows_the_backbone_and_follows_the_schedule():
    class Net(nn.Module):
        def __init__(self):
            super().__init__()
            self.backbone = nn.Linear(3, 3)
            self.head = nn.Linear(3, 1)

    net = Net()
    cfg = OptimConfig(optimizer="adamw", lr=0.01, weight_decay=1e-3, max_iters=10, warmup=0, milestones=(5,))
    optimizer = build_optimizer(net, dataclasses.replace(cfg, backbone_lr_factor=0.1))
    groups = [(g["lr"], g["weight_decay"], {id(p) for p in g["params"]}) for g in optimizer.param_groups]
    assert groups == [
        (0.01, 1e-3, {id(net.head.weight)}),
        (0.01, 0.0, {id(net.head.bias)}),
        (pytest.approx(0.001), 1e-3, {id(net.backbone.weight)}),
        (pytest.approx(0.001), 0.0, {id(net.backbone.bias)}),
    ]
    scheduler = build_scheduler(optimizer, cfg, iters_per_epoch=10)
    for _ in range(6):
        optimizer.step()
        scheduler.step()
    assert [g["lr"] for g in optimizer.param_groups] == pytest.approx([0.001, 0.001, 0.0001, 0.0001])
    # factor 1: the two groups of a plain run, so its checkpoints' optimiser state still loads
    assert len(build_optimizer(net, cfg).param_groups) == 2
    with pytest.raises(ValueError, match="backbone_lr_factor"):
        OptimConfig(backbone_lr_factor=0.0)


# --- training -------------------------------------------------------------------------------


@pytest.mark.training
def test_regression_converges_logs_every_term_and_writes_tensorboard(tmp_path):
    torch.manual_seed(0)
    model = nn.Linear(3, 1)
    seen: dict[int, tuple[float, float]] = {}

    def loss_fn(model, batch, ctx):
        x, y = batch
        mse = ((model(x).squeeze(-1) - y) ** 2).mean()
        reg = 1e-4 * model.weight.pow(2).sum()
        seen[ctx.iteration] = (mse.item(), reg.item())
        return {"mse": mse, "reg": reg}  # no "loss" key: the engine optimises the sum

    optim = OptimConfig(
        lr=0.1, momentum=0.5, batch_size=8, epochs=10, warmup=1, warmup_factor=0.1, milestones=(8,), weight_decay=0.0
    )
    result = train(model, _regression(), None, loss_fn, optim, CPU, tmp_path, {"run": "regression"}, progress=True)

    assert result.iterations == 40 and result.epochs == 10
    assert seen[0][0] > 1.0 and result.losses["mse"] < 1e-4  # converges: the data is noise-free
    assert torch.allclose(model.weight.detach(), torch.tensor([[1.0, -2.0, 0.5]]), atol=0.01)
    assert model.bias.item() == pytest.approx(0.3, abs=0.01)
    records = _records(tmp_path, "train")
    assert [r["iteration"] for r in records] == list(range(40))
    for r in records:
        mse, reg = seen[r["iteration"]]
        assert r["losses"]["mse"] == pytest.approx(mse) and r["losses"]["reg"] == pytest.approx(reg)
        assert r["losses"]["loss"] == pytest.approx(mse + reg)
        assert r["lr"] == pytest.approx(lr_at(r["iteration"], optim, 4))
        assert r["epoch"] == r["iteration"] // 4 and r["images_per_s"] > 0
    assert list((tmp_path / "tb").glob("events.out.tfevents.*"))

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(tmp_path / "tb"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"train/mse", "train/reg", "train/loss", "train/lr", "train/images_per_s"} <= tags
    assert [e.step for e in events.Scalars("train/mse")] == list(range(40))
    assert events.Scalars("train/mse")[5].value == pytest.approx(seen[5][0])


def test_cpu_bf16_autocasts_the_forward_and_keeps_fp32_weights(tmp_path):
    torch.manual_seed(0)
    model = nn.Linear(3, 1)
    seen: list[tuple[bool, torch.dtype]] = []

    def loss_fn(model, batch, ctx):
        x, y = batch
        out = model(x).squeeze(-1)
        seen.append((torch.is_autocast_enabled("cpu"), out.dtype))
        return {"mse": ((out.float() - y) ** 2).mean()}

    optim = OptimConfig(lr=0.1, momentum=0.5, batch_size=8, epochs=10, warmup=1, milestones=(8,), weight_decay=0.0)
    cfg = TrainConfig(seed=0, device="cpu", log_every=1, cpu_bf16=True)
    result = train(model, _regression(), None, loss_fn, optim, cfg, tmp_path, {"run": "bf16"}, progress=False)
    assert set(seen) == {(True, torch.bfloat16)}  # the linear layer ran in bf16
    assert model.weight.dtype == torch.float32  # the master weights and the optimiser stay fp32
    # bf16 keeps ~3 significant digits: the fit is close, not exact
    assert torch.allclose(model.weight.detach(), torch.tensor([[1.0, -2.0, 0.5]]), atol=0.05)
    assert result.losses["mse"] < 1e-2
    seen.clear()
    train(nn.Linear(3, 1), _regression(), None, loss_fn, optim, CPU, tmp_path / "fp32", {}, progress=False)
    assert set(seen) == {(False, torch.float32)}


def test_cpu_bf16_auto_follows_the_cpu(monkeypatch, tmp_path):
    from uni6d.config import ConfigError

    engine = importlib.import_module("uni6d.engine.train")

    assert from_dict(TrainConfig, {"cpu_bf16": "auto"}).cpu_bf16 == "auto"
    with pytest.raises(ConfigError, match="cpu_bf16"):
        from_dict(TrainConfig, {"cpu_bf16": "yes"})
    for native in (True, False):
        monkeypatch.setattr(engine, "_cpu_has_bf16", lambda native=native: native)
        assert engine.resolve_cpu_bf16("auto") is native
        assert engine.resolve_cpu_bf16(True) and not engine.resolve_cpu_bf16(False)
    seen = []

    def loss_fn(model, batch, ctx):
        seen.append(torch.is_autocast_enabled("cpu"))
        return _mse(model, batch, ctx)

    optim = OptimConfig(lr=0.1, momentum=0.5, batch_size=8, epochs=1, warmup=1, milestones=(8,), weight_decay=0.0)
    cfg = TrainConfig(seed=0, device="cpu", log_every=1, cpu_bf16="auto")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # auto never warns: it only turns bf16 on where it is native
        train(nn.Linear(3, 1), _regression(), None, loss_fn, optim, cfg, tmp_path, {}, progress=False)
    assert set(seen) == {False}  # _cpu_has_bf16 is patched to False last


def test_log_every_averages_the_window(tmp_path):
    model = nn.Linear(3, 1)
    seen = {}

    def loss_fn(model, batch, ctx):
        out = _mse(model, batch, ctx)
        seen[ctx.iteration] = out["mse"].item()
        return out

    cfg = TrainConfig(device="cpu", log_every=3)
    train(
        model,
        _regression(16),
        None,
        loss_fn,
        OptimConfig(lr=0.05, batch_size=4, epochs=2),
        cfg,
        tmp_path,
        {},
        progress=False,
    )
    records = _records(tmp_path, "train")
    assert [r["iteration"] for r in records] == [2, 5, 7]  # every 3 steps, and the last one
    assert records[1]["losses"]["mse"] == pytest.approx(np.mean([seen[3], seen[4], seen[5]]))
    assert records[2]["losses"]["mse"] == pytest.approx(np.mean([seen[6], seen[7]]))


def test_checkpoint_contents_and_config_round_trip(tmp_path):
    model = nn.Linear(3, 1)
    optim = OptimConfig(lr=0.05, batch_size=4, epochs=3, milestones=(2,))
    config = {"optim": to_dict(optim), "train": to_dict(CPU), "name": "regression"}
    extra = {"mean": [0.1, 0.2, 0.3], "std": torch.ones(3), "class_ids": [1, 5]}
    cfg = TrainConfig(device="cpu", log_every=1, checkpoint_every=5)
    result = train(model, _regression(16), None, _mse, optim, cfg, tmp_path, config, extra_state=extra, progress=False)

    assert sorted(p.name for p in tmp_path.glob("*.pth")) == [
        "final.pth",
        "iter_0000005.pth",
        "iter_0000010.pth",
        "last.pth",
    ]
    lean = TrainConfig(device="cpu", log_every=1, checkpoint_every=5, keep_checkpoints=False)
    train(nn.Linear(3, 1), _regression(16), None, _mse, optim, lean, tmp_path / "lean", config, progress=False)
    assert sorted(p.name for p in (tmp_path / "lean").glob("*.pth")) == ["final.pth", "last.pth"]
    assert result.final_checkpoint == tmp_path / "final.pth"
    raw = torch.load(tmp_path / "final.pth", weights_only=True)  # plain data, no code
    assert {
        "format",
        "version",
        "model",
        "optimizer",
        "scheduler",
        "scaler",
        "epoch",
        "iteration",
        "rng",
        "config",
        "extra_state",
        "metrics",
    } <= set(raw)
    assert raw["format"] == "uni6d-checkpoint" and raw["iteration"] == 12 and raw["epoch"] == 3
    assert raw["scaler"] == {}  # no AMP on CPU
    assert raw["scheduler"]["last_epoch"] == 12
    for key, value in model.state_dict().items():
        assert torch.equal(raw["model"][key], value)
    assert read_checkpoint_config(tmp_path / "final.pth") == config
    assert from_dict(OptimConfig, read_checkpoint_config(raw)["optim"]) == optim
    assert raw["extra_state"]["mean"] == [0.1, 0.2, 0.3] and raw["extra_state"]["class_ids"] == [1, 5]
    assert torch.equal(raw["extra_state"]["std"], torch.ones(3))
    assert load_checkpoint(tmp_path / "iter_0000005.pth")["iteration"] == 5
    # the names of one save are one file on disk, the earlier saves their own
    assert (tmp_path / "final.pth").stat().st_ino == (tmp_path / "last.pth").stat().st_ino
    assert (tmp_path / "iter_0000010.pth").stat().st_ino != (tmp_path / "last.pth").stat().st_ino
    rng = raw["rng"]
    assert len(rng) == 1 and set(rng[0]) == {"torch", "cuda", "numpy", "python"}


def test_config_dataclass_is_stored_as_its_dict(tmp_path):
    optim = OptimConfig(lr=0.05, batch_size=4, epochs=1)
    train(nn.Linear(3, 1), _regression(8), None, _mse, optim, CPU, tmp_path, optim, progress=False)
    assert read_checkpoint_config(tmp_path / "final.pth") == to_dict(optim)


def test_iteration_mode_and_evaluation_schedule(tmp_path):
    model = nn.Sequential(nn.Linear(3, 4), nn.Dropout(0.1), nn.Linear(4, 1))
    calls = []

    def evaluate_fn(model, ctx):
        calls.append((ctx.epoch, ctx.iteration, model.training, torch.is_grad_enabled()))
        return {"score": float(len(calls))}

    optim = OptimConfig(lr=0.05, batch_size=4, max_iters=22, warmup=3, milestones=(10,))
    result = train(
        model,
        _regression(16),
        None,
        _mse,
        optim,
        CPU,
        tmp_path,
        {},
        evaluate_fn=evaluate_fn,
        eval_every_epochs=2,
        progress=False,
    )
    # 4 steps per epoch: evaluations after epochs 2 and 4 (iterations 8, 16) and at the end (22).
    assert calls == [(1, 8, False, False), (3, 16, False, False), (5, 22, False, False)]
    assert model.training
    assert result.iterations == 22 and result.epochs == 5 and result.metrics == {"score": 3.0}
    assert [r["metrics"]["score"] for r in _records(tmp_path, "eval")] == [1.0, 2.0, 3.0]
    assert load_checkpoint(tmp_path / "final.pth")["metrics"] == {"score": 3.0}
    assert sorted(p.name for p in tmp_path.glob("*.pth")) == ["final.pth", "last.pth"]


# --- resume ---------------------------------------------------------------------------------


class _NoisyDataset(torch.utils.data.Dataset):
    """Fixed data plus noise from numpy and python ``random`` (what augmentations draw on)."""

    def __init__(self) -> None:
        g = torch.Generator().manual_seed(1)
        self.x = torch.randn(16, 3, generator=g)
        self.y = torch.sin(self.x.sum(dim=1))

    def __len__(self) -> int:
        return 16

    def __getitem__(self, i: int):
        noise = torch.as_tensor(np.random.normal(0.0, 0.05, 3), dtype=torch.float32) + random.uniform(-0.05, 0.05)
        return i, self.x[i] + noise, self.y[i]


def _resume_model() -> nn.Module:
    torch.manual_seed(2)
    return nn.Sequential(nn.Linear(3, 16), nn.Tanh(), nn.Dropout(0.3), nn.Linear(16, 1))


class _Killed(Exception):
    pass


def _resume_run(out_dir: Path, kill_at: int | None = None, resume: bool = False) -> tuple[nn.Module, list]:
    seen = []

    def loss_fn(model, batch, ctx):
        if ctx.iteration == kill_at:
            raise _Killed
        ids, x, y = batch
        seen.append((ctx.iteration, ctx.epoch, ids.tolist()))
        return {"mse": ((model(x).squeeze(-1) - y) ** 2).mean()}

    optim = OptimConfig(lr=0.05, batch_size=4, epochs=3, warmup=1, warmup_factor=0.2, milestones=(2,), gamma=0.3)
    cfg = TrainConfig(seed=7, device="cpu", log_every=1, checkpoint_every=3)
    model = _resume_model()
    train(model, _NoisyDataset(), None, loss_fn, optim, cfg, out_dir, {"run": "resume"}, resume=resume, progress=False)
    return model, seen


@pytest.mark.training
def test_resume_after_a_kill_equals_an_uninterrupted_run(tmp_path):
    model_a, seen_a = _resume_run(tmp_path / "a")
    with pytest.raises(_Killed):  # 4 steps per epoch, checkpoints at 3, 6, 9: killed mid-epoch 1
        _resume_run(tmp_path / "b", kill_at=7)
    assert load_checkpoint(tmp_path / "b" / "last.pth")["iteration"] == 6
    model_b, seen_b = _resume_run(tmp_path / "b", resume=True)

    assert seen_b[0][:2] == (6, 1)  # resumed at the third batch of epoch 1
    assert seen_b == seen_a[6:]  # the same batches, in the same order
    assert [ids for _, _, ids in seen_a[:4]] != [ids for _, _, ids in seen_a[4:8]]  # reshuffled per epoch
    for (name, a), b in zip(model_a.state_dict().items(), model_b.state_dict().values()):
        assert torch.allclose(a, b, atol=1e-6, rtol=0), name
    opt_a = load_checkpoint(tmp_path / "a" / "final.pth")["optimizer"]["state"]
    opt_b = load_checkpoint(tmp_path / "b" / "final.pth")["optimizer"]["state"]
    assert opt_a.keys() == opt_b.keys() and len(opt_a) == 4
    for key in opt_a:
        assert torch.allclose(opt_a[key]["momentum_buffer"], opt_b[key]["momentum_buffer"], atol=1e-6, rtol=0)
    # The log lines of the steps lost with the kill are dropped; the log reads like run A's.
    log_a, log_b = _records(tmp_path / "a", "train"), _records(tmp_path / "b", "train")
    assert [r["iteration"] for r in log_b] == list(range(12))
    for a, b in zip(log_a, log_b):
        assert a["losses"]["mse"] == pytest.approx(b["losses"]["mse"], abs=1e-6) and a["lr"] == b["lr"]


def test_resume_requires_a_checkpoint_and_fresh_runs_refuse_an_old_one(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"--resume.*last\.pth"):  # the API's and the CLI's names
        train(
            nn.Linear(3, 1),
            _regression(8),
            None,
            _mse,
            OptimConfig(batch_size=4, epochs=1),
            CPU,
            tmp_path,
            {},
            resume=True,
            progress=False,
        )
    (tmp_path / "log.jsonl").write_text('{"event": "train", "iteration": 99, "losses": {}}\n')  # a stale log
    train(
        nn.Linear(3, 1),
        _regression(8),
        None,
        _mse,
        OptimConfig(batch_size=4, epochs=1),
        CPU,
        tmp_path,
        {},
        progress=False,
    )
    assert [r["iteration"] for r in _records(tmp_path, "train")] == [0, 1]  # a fresh run starts a fresh log
    with pytest.raises(ValueError, match=r"\(--out\) .* already holds a run.*\(--resume\)"):
        train(
            nn.Linear(3, 1),
            _regression(8),
            None,
            _mse,
            OptimConfig(batch_size=4, epochs=1),
            CPU,
            tmp_path,
            {},
            progress=False,
        )


# --- non-finite losses ----------------------------------------------------------------------


def test_a_nan_loss_skips_that_step_and_is_logged(tmp_path):
    model = nn.Linear(3, 1)
    weights = {}

    def loss_fn(model, batch, ctx):
        weights[ctx.iteration] = model.weight.detach().clone()
        out = _mse(model, batch, ctx)
        if ctx.iteration == 2:
            return {"mse": out["mse"] * float("nan")}
        return out

    optim = OptimConfig(lr=0.05, batch_size=4, epochs=2, weight_decay=0.0)
    result = train(model, _regression(16), None, loss_fn, optim, CPU, tmp_path, {}, progress=False)
    assert result.bad_steps == 1 and result.iterations == 8
    assert torch.equal(weights[3], weights[2])  # step 2 changed nothing
    assert not torch.equal(weights[2], weights[1]) and not torch.equal(weights[4], weights[3])
    (bad,) = _records(tmp_path, "bad_step")
    assert bad["iteration"] == 2 and bad["losses"] == {"mse": "nan", "loss": "nan"}
    assert bad["reason"] == "non-finite loss"
    assert [r["iteration"] for r in _records(tmp_path, "train")] == [0, 1, 3, 4, 5, 6, 7]


def test_gradient_clipping_and_a_non_finite_gradient_norm(tmp_path):
    model = nn.Linear(3, 1)
    params = {}

    def loss_fn(model, batch, ctx):
        params[ctx.iteration] = torch.cat([model.weight.detach().flatten(), model.bias.detach()])
        out = {"mse": 1e3 * _mse(model, batch, ctx)["mse"]}
        if ctx.iteration == 1:  # finite loss, NaN gradient: d sqrt(|x|)/dx at 0
            out["pole"] = (model.weight * 0).abs().sqrt().sum()
        return out

    optim = OptimConfig(lr=1.0, momentum=0.0, weight_decay=0.0, batch_size=4, epochs=1, warmup=0, grad_clip_norm=0.01)
    train(model, _regression(12), None, loss_fn, optim, CPU, tmp_path, {}, progress=False)
    assert (params[1] - params[0]).norm().item() == pytest.approx(0.01, rel=1e-4)  # lr * clipped norm
    assert torch.equal(params[2], params[1])  # the NaN-gradient step was skipped
    (bad,) = _records(tmp_path, "bad_step")
    assert bad["iteration"] == 1 and bad["reason"] == "non-finite gradient norm"
    assert bad["losses"]["pole"] == 0.0


def test_consecutive_nan_losses_stop_the_run(tmp_path):
    calls = []

    def loss_fn(model, batch, ctx):
        calls.append(ctx.iteration)
        return {"rt": model(batch[0]).mean() * float("inf"), "abc": torch.tensor(0.5)}

    cfg = TrainConfig(device="cpu", max_bad_steps=3)
    with pytest.raises(RuntimeError, match=r"3 consecutive steps.*iteration 2.*rt=-?(nan|inf)") as err:
        train(
            nn.Linear(3, 1),
            _regression(16),
            None,
            loss_fn,
            OptimConfig(batch_size=4, epochs=2),
            cfg,
            tmp_path,
            {},
            progress=False,
        )
    assert "abc=0.5" in str(err.value) and "(train.max_bad_steps=3)" in str(err.value)  # the config key
    assert calls == [0, 1, 2]
    assert not (tmp_path / "last.pth").exists()


# --- errors and helpers ---------------------------------------------------------------------


def test_argument_errors(tmp_path):
    ds, optim = _regression(8), OptimConfig(batch_size=4, epochs=1)
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    with pytest.raises(ValueError, match="out_dir .* not a folder"):
        train(nn.Linear(3, 1), ds, None, _mse, optim, CPU, a_file, {}, progress=False)
    frozen = nn.Linear(3, 1).requires_grad_(False)
    with pytest.raises(ValueError, match="no trainable parameter"):
        train(frozen, ds, None, _mse, optim, CPU, tmp_path / "r1", {}, progress=False)
    with pytest.raises(ValueError, match="fewer than one global batch of 16"):
        train(nn.Linear(3, 1), ds, None, _mse, OptimConfig(batch_size=16), CPU, tmp_path / "r2", {}, progress=False)
    with pytest.raises(TypeError, match=r"extra_state\['mean'\] is a numpy.ndarray"):
        train(
            nn.Linear(3, 1),
            ds,
            None,
            _mse,
            optim,
            CPU,
            tmp_path / "r3",
            {},
            extra_state={"mean": np.zeros(3)},
            progress=False,
        )
    with pytest.raises(TypeError, match="loss_fn must return a non-empty dict"):
        train(
            nn.Linear(3, 1), ds, None, lambda m, b, c: m(b[0]).mean(), optim, CPU, tmp_path / "r4", {}, progress=False
        )
    with pytest.raises(TypeError, match="'mse' must be a scalar tensor, got a tensor of shape"):
        train(
            nn.Linear(3, 1), ds, None, lambda m, b, c: {"mse": m(b[0])}, optim, CPU, tmp_path / "r5", {}, progress=False
        )
    with pytest.raises(ValueError, match="does not depend on any trainable parameter"):
        train(
            nn.Linear(3, 1),
            ds,
            None,
            lambda m, b, c: {"mse": torch.tensor(1.0)},
            optim,
            CPU,
            tmp_path / "r6",
            {},
            progress=False,
        )
    with pytest.raises(TypeError, match="optim_cfg"):
        train(nn.Linear(3, 1), ds, None, _mse, {"lr": 0.1}, CPU, tmp_path / "r7", {}, progress=False)
    with pytest.raises(ValueError, match="max_bad_steps"):
        train(
            nn.Linear(3, 1),
            ds,
            None,
            _mse,
            optim,
            TrainConfig(device="cpu", max_bad_steps=0),
            tmp_path / "r8",
            {},
            progress=False,
        )


Pair = namedtuple("Pair", "a b")


@dataclass(frozen=True)
class _Batch:
    image: torch.Tensor
    targets: list
    name: str


def test_move_to_device_keeps_the_structure():
    batch = {
        "x": torch.zeros(2),
        "pair": Pair(torch.ones(1), 3),
        "box": _Batch(torch.zeros(1, 2), [{"m": torch.ones(2, 2)}], "f0"),
        "ids": [torch.arange(2), "a"],
    }
    moved = move_to_device(batch, torch.device("meta"))
    assert moved["x"].device.type == "meta" and isinstance(moved["pair"], Pair) and moved["pair"].b == 3
    assert isinstance(moved["box"], _Batch) and moved["box"].image.is_meta and moved["box"].name == "f0"
    assert moved["box"].targets[0]["m"].is_meta and moved["ids"][0].is_meta and moved["ids"][1] == "a"
    assert batch["x"].device.type == "cpu"  # the input is left alone


def test_datasets_with_set_epoch_learn_the_epoch_before_loading(tmp_path):
    class EpochAware(torch.utils.data.Dataset):
        def __init__(self):
            self.base, self.epoch, self.seen = _regression(16), None, []

        def set_epoch(self, epoch):
            self.epoch = epoch

        def __len__(self):
            return len(self.base)

        def __getitem__(self, i):
            self.seen.append(self.epoch)
            return self.base[i]

    data = EpochAware()
    optim = OptimConfig(lr=0.01, batch_size=8, epochs=3, warmup=0, milestones=())
    train(nn.Linear(3, 1), data, None, _mse, optim, CPU, tmp_path, {}, progress=False)
    assert data.seen == [0] * 16 + [1] * 16 + [2] * 16
