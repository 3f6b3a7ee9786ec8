"""Checkpoints: atomic plain-data writes, weights_only reads, clear errors, weight loading."""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import pytest
import torch
from torch import nn

from uni6d.engine import check_plain_data, load_checkpoint, load_model_weights, read_checkpoint_config, save_checkpoint


class _Opaque:
    """A class that only pickle (never weights_only) can rebuild."""

    def __init__(self) -> None:
        self.value = 3


def test_round_trip_of_plain_data(tmp_path):
    state = {
        "model": OrderedDict(w=torch.arange(6.0).reshape(2, 3)),
        "epoch": 3,
        "lr": 0.5,
        "name": "run",
        "none": None,
        "flags": [True, False],
        "pair": (1, 2.0),
        "nested": {"ids": [1, 5], 7: "seven"},
        "dtype": torch.float16,
    }
    path = save_checkpoint(tmp_path / "sub" / "a.pth", state)
    assert path == tmp_path / "sub" / "a.pth"
    loaded = load_checkpoint(path)
    assert torch.equal(loaded["model"]["w"], state["model"]["w"])
    assert {k: v for k, v in loaded.items() if k != "model"} == {k: v for k, v in state.items() if k != "model"}
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == ["a.pth"]  # no temporary file left


def test_a_refused_state_leaves_the_old_file_intact(tmp_path):
    path = save_checkpoint(tmp_path / "a.pth", {"epoch": 1})
    with pytest.raises(TypeError, match=r"state\['extra'\]\['mean'\] is a numpy.ndarray"):
        save_checkpoint(path, {"epoch": 2, "extra": {"mean": np.zeros(3)}})
    assert load_checkpoint(path) == {"epoch": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.pth"]


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (np.float64(1.0), r"state\['v'\] is a numpy.float64"),
        (_Opaque(), r"state\['v'\] is a .*_Opaque"),
        ({1, 2}, r"state\['v'\] is a builtins.set"),
        (torch.__version__, r"state\['v'\] is a torch.torch_version.TorchVersion"),  # a str subclass
        ({(1, 2): 3}, r"state\['v'\] has a key \(1, 2\)"),
        ([1, [2, np.int64(3)]], r"state\['v'\]\[1\]\[1\] is a numpy.int64"),
    ],
)
def test_check_plain_data_names_the_offending_value(value, message):
    with pytest.raises(TypeError, match=message):
        check_plain_data({"v": value})


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.pth"):
        load_checkpoint(tmp_path / "missing.pth")
    text = tmp_path / "notes.pth"
    text.write_text("these are not weights\n")
    with pytest.raises(
        ValueError,
        match=r"^\S*notes.pth: not a uni6d checkpoint \(expected a torch .pth file written "
        r"by uni6d train, got text \('these are not weights'...\)\)$",
    ):
        load_checkpoint(text)
    (tmp_path / "empty.pth").write_bytes(b"")
    with pytest.raises(ValueError, match=r"empty.pth: not a uni6d checkpoint .* got an empty file\)$"):
        load_checkpoint(tmp_path / "empty.pth")
    code = tmp_path / "code.pth"
    torch.save({"obj": _Opaque()}, code)  # needs the class, i.e. code, to load
    with pytest.raises(
        ValueError,
        match=r"code.pth: refused: it asks to run Python code when loaded .*_Opaque\).*"
        r"weights_only=True\) and never runs code",
    ) as info:
        load_checkpoint(code)
    assert "\n" not in str(info.value)
    torn = tmp_path / "torn.pth"
    torn.write_bytes(save_checkpoint(tmp_path / "whole.pth", {"w": torch.zeros(100)}).read_bytes()[:300])
    torn_message = r"torn.pth: a truncated or corrupt checkpoint \(RuntimeError: PytorchStreamReader failed reading zip"
    with pytest.raises(ValueError, match=torn_message + r" archive[^.]*\); copy or export") as info:
        load_checkpoint(torn)
    assert "\n" not in str(info.value)
    a_list = tmp_path / "list.pth"
    torch.save([torch.zeros(1)], a_list)
    with pytest.raises(ValueError, match="list.pth holds a list, expected a dict"):
        load_checkpoint(a_list)


def test_a_pickle_that_runs_code_is_refused_without_running_it(tmp_path):
    import os
    import pickle

    marker = tmp_path / "ran"

    class Evil:
        def __reduce__(self):
            return (os.mkdir, (str(marker),))

    for name, write in (
        ("zip.pth", lambda p: torch.save({"x": Evil()}, p)),
        ("legacy.pth", lambda p: p.write_bytes(pickle.dumps(Evil(), protocol=4))),
    ):
        write(tmp_path / name)
        with pytest.raises(ValueError, match=rf"{name}: refused: it asks to run Python code when loaded"):
            load_checkpoint(tmp_path / name)
    assert not marker.exists()


def test_stale_temporaries_of_killed_writes_are_removed(tmp_path):
    from uni6d.engine.checkpoint import remove_stale_temporaries

    run = tmp_path / "run"
    save_checkpoint(run / "last.pth", {"epoch": 1})
    stale = [run / ".iter_0000010.pth.k2j3h4g5.tmp", run / ".last.pth.abcdefgh.tmp"]
    for p in stale:
        p.write_bytes(b"half a checkpoint")
    (run / "sub").mkdir()
    (run / "sub" / ".x.pth.aaaaaaaa.tmp").write_bytes(b"")  # another folder: not this run's
    (run / "notes.tmp").write_text("mine")  # not an atomic_write temporary (no leading dot)
    assert sorted(remove_stale_temporaries(run)) == sorted(stale)
    assert sorted(p.name for p in run.iterdir()) == ["last.pth", "notes.tmp", "sub"]
    assert remove_stale_temporaries(tmp_path / "nowhere") == []


def test_resume_and_save_remove_the_temporaries_a_kill_left(tmp_path):
    from uni6d.config import OptimConfig, TrainConfig
    from uni6d.engine import train

    data = torch.utils.data.TensorDataset(torch.randn(8, 3), torch.randn(8))

    def loss_fn(model, batch, ctx):
        x, y = batch
        return {"mse": ((model(x).squeeze(-1) - y) ** 2).mean()}

    optim, cfg = OptimConfig(lr=0.01, batch_size=4, epochs=1, milestones=()), TrainConfig(device="cpu", log_every=1)
    train(nn.Linear(3, 1), data, None, loss_fn, optim, cfg, tmp_path, {}, progress=False)
    killed = tmp_path / ".last.pth.x1y2z3w4.tmp"  # what kill -9 during a checkpoint write leaves
    killed.write_bytes(b"\0" * 1000)
    more = OptimConfig(lr=0.01, batch_size=4, epochs=2, milestones=())
    train(nn.Linear(3, 1), data, None, loss_fn, more, cfg, tmp_path, {}, resume=True, progress=False)
    assert not killed.exists() and not list(tmp_path.glob(".*.tmp"))
    assert load_checkpoint(tmp_path / "final.pth")["iteration"] == 4


def test_publish_weights_records_no_machine_path_and_carries_the_objects(tmp_path):
    from uni6d.engine.checkpoint import publish_weights, read_checkpoint_objects
    from uni6d.models3d import ObjectModel

    elsewhere, weights = tmp_path / "runs" / "v2", tmp_path / "weights"
    seg = save_checkpoint(weights / "seg.pth", {"format": "uni6d-checkpoint", "model": {}})
    src = save_checkpoint(
        elsewhere / "final.pth",
        {
            "format": "uni6d-checkpoint",
            "model": {"w": torch.ones(2)},
            "optimizer": {"state": {}},
            "rng": [],
            "config": {
                "seg_checkpoint": str(seg),
                "data": {"path": str(tmp_path / "data"), "train_split": "train"},
                "model": {"pretrained": "/home/me/resnet18.pth", "fpn_channels": 32},
            },
            "extra_state": {"task": "pose", "class_ids": [3], "seg_checkpoint": str(seg)},
        },
    )
    pts = np.array([[0.0, 0, 0], [0.02, 0, 0], [0, 0.03, 0], [0, 0, 0.04]])
    cube = ObjectModel(
        obj_id=3,
        name="cube",
        vertices=pts,
        faces=None,
        points=pts,
        diameter=0.05,
        bbox_min=np.zeros(3),
        bbox_size=np.array([0.02, 0.03, 0.04]),
    )
    out = publish_weights(src, weights / "pose.pth", models={3: cube})
    ckpt = load_checkpoint(out)
    assert "optimizer" not in ckpt and "rng" not in ckpt
    assert ckpt["config"]["seg_checkpoint"] == ckpt["extra_state"]["seg_checkpoint"] == "seg.pth"
    assert ckpt["config"]["data"] == {"path": "", "train_split": "train"}
    assert ckpt["config"]["model"] == {"pretrained": "", "fpn_channels": 32}
    assert ckpt["exported"] == {"from": "v2/final.pth", "half": False}
    objects = read_checkpoint_objects(out)
    assert list(objects) == [3] and objects[3].name == "cube" and objects[3].diameter == 0.05
    np.testing.assert_allclose(objects[3].points, pts, atol=1e-7)
    np.testing.assert_allclose(objects[3].bbox_size, [0.02, 0.03, 0.04])
    assert read_checkpoint_objects(src) == {}
    # publishing again in place changes nothing; a step-1 file outside the folder is refused
    again = publish_weights(out, out)
    assert load_checkpoint(again)["config"] == ckpt["config"]
    with pytest.raises(ValueError, match=r"seg.pth must lie in .*weights2 \(or below\)"):
        publish_weights(src, tmp_path / "weights2" / "pose.pth")


def test_relative_recorded_paths_are_looked_up_beside_the_checkpoint(tmp_path, monkeypatch):
    from uni6d.engine.checkpoint import resolve_recorded_path

    (tmp_path / "w").mkdir()
    (tmp_path / "w" / "seg.pth").write_bytes(b"x")
    ckpt = tmp_path / "w" / "pose.pth"
    assert resolve_recorded_path(ckpt, "seg.pth") == str(tmp_path / "w" / "seg.pth")
    assert resolve_recorded_path(ckpt, "/abs/seg.pth") == "/abs/seg.pth"
    assert resolve_recorded_path(ckpt, "") == ""
    monkeypatch.chdir(tmp_path)
    assert resolve_recorded_path(ckpt, "data/old") == "data/old"  # older runs: relative to where they ran


def _net() -> nn.Module:
    return nn.Sequential(nn.Linear(2, 3), nn.ReLU(), nn.Linear(3, 1))


def test_load_model_weights_from_path_checkpoint_and_state_dict(tmp_path):
    torch.manual_seed(0)
    source = _net()
    path = save_checkpoint(tmp_path / "c.pth", {"format": "uni6d-checkpoint", "model": source.state_dict()})
    for given in (
        path,
        load_checkpoint(path),
        source.state_dict(),
        {f"module.{k}": v for k, v in source.state_dict().items()},
    ):  # saved from DDP
        target = _net()
        assert load_model_weights(target, given) == ([], [])
        for a, b in zip(source.parameters(), target.parameters()):
            assert torch.equal(a, b)


def test_load_model_weights_mismatches():
    source = _net().state_dict()
    partial = {k: v for k, v in source.items() if k.startswith("0.")}
    with pytest.raises(ValueError, match=r"2 missing \(e.g. \['2.weight', '2.bias'\]\).*strict=False"):
        load_model_weights(_net(), partial)
    target = _net()
    missing, unexpected = load_model_weights(target, {**partial, "head.w": torch.zeros(1)}, strict=False)
    assert missing == ["2.weight", "2.bias"] and unexpected == ["head.w"]
    assert torch.equal(target[0].weight, partial["0.weight"])
    with pytest.raises(ValueError, match=r"0.weight: \(4, 2\) in the given state, \(3, 2\) in the model"):
        load_model_weights(_net(), {**source, "0.weight": torch.zeros(4, 2)}, strict=False)
    with pytest.raises(ValueError, match="entry 'epoch' is not a tensor"):
        load_model_weights(_net(), {**source, "epoch": 3})


def test_read_checkpoint_config(tmp_path):
    config = {"optim": {"lr": 0.005, "milestones": [15, 25, 35]}, "name": "seg"}
    path = save_checkpoint(tmp_path / "c.pth", {"config": config})
    assert read_checkpoint_config(path) == config
    assert read_checkpoint_config({"config": config}) == config
    with pytest.raises(ValueError, match="no resolved config"):
        read_checkpoint_config({"model": {}})
