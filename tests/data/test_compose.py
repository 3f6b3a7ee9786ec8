import numpy as np
import pytest
import torch

from uni6d.data.base import DatasetInfo, PoseDataset
from uni6d.data.compose import MixedDataset, count_real_used
from uni6d.models3d import ObjectModel
from uni6d.structures import Instance, RGBDFrame

H, W = 32, 48
CUBE = np.array([[x, y, z] for x in (0.0, 0.1) for y in (0.0, 0.1) for z in (0.0, 0.1)])


class TinyDataset(PoseDataset):
    """n in-memory frames; the frame's pixel (0, 0) red channel holds its index (to trace it)."""

    def __init__(self, name, n, obj_ids=(1, 2), model_shift_m=0.0, scene=1):
        self.root, self.split = f"/mem/{name}", "train"
        self.info = DatasetInfo(name=name, obj_ids=tuple(obj_ids), obj_names={i: f"o{i}" for i in obj_ids})
        self._ids = [f"{scene:06d}/{i:06d}" for i in range(n)]
        self._shift = model_shift_m
        self.loaded = []

    def frame_ids(self):
        return list(self._ids)

    def load_frame(self, frame_id):
        index = self._ids.index(frame_id)
        self.loaded.append(frame_id)
        rgb = np.zeros((H, W, 3), np.uint8)
        rgb[0, 0, 0] = index
        mask = np.zeros((H, W), bool)
        mask[4:10, 5:20] = True
        inst = Instance(obj_id=self.info.obj_ids[0], R_m2c=np.eye(3), t_m2c=[0, 0, 0.5], mask_visib=mask)
        return RGBDFrame(
            rgb=rgb,
            depth_m=np.ones((H, W), np.float32),
            K=np.eye(3),
            instances=[inst],
            frame_id=frame_id,
            scene_id=int(frame_id[:6]),
            im_id=index,
        )

    def _load_models(self):
        return {i: ObjectModel.from_mesh(i, f"o{i}", CUBE + self._shift, None, n_points=8) for i in self.info.obj_ids}


def test_count_real_used_rounds_half_up_and_keeps_one():
    assert count_real_used(0.0, 200) == 0
    assert count_real_used(0.01, 200) == 2  # 0.01 * 200 = 2
    assert count_real_used(0.01, 250) == 3  # 2.5 rounds up (round() would give 2)
    assert count_real_used(0.01, 49) == 1  # 0.49 -> 0, but a share > 0 keeps one frame
    assert count_real_used(0.1, 25) == 3  # 2.5 -> 3
    assert count_real_used(0.29, 100) == 29  # 28.999999999999996 is still 29
    assert count_real_used(1.0, 7) == 7
    assert count_real_used(0.5, 0) == 0


def test_subsets_are_nested_and_seeded():
    syn, real = TinyDataset("syn", 5), TinyDataset("real", 200, scene=48)
    used = {s: set(MixedDataset(syn, real, s, seed=3).selected_real_ids()) for s in (0.0, 0.01, 0.1, 1.0)}
    assert [len(used[s]) for s in (0.0, 0.01, 0.1, 1.0)] == [0, 2, 20, 200]
    assert used[0.0] < used[0.01] < used[0.1] < used[1.0] == set(real.frame_ids())
    again = MixedDataset(syn, real, 0.1, seed=3).selected_real_ids()
    other = MixedDataset(syn, real, 0.1, seed=4).selected_real_ids()
    assert set(again) == used[0.1] and set(other) != used[0.1]
    assert again == sorted(again)  # reported in the real split's order
    # a random subset, not the first frames of the split
    assert again != real.frame_ids()[:20]


def test_ids_namespaced_and_load_dispatches():
    syn_a, syn_b = TinyDataset("a", 3), TinyDataset("b", 2)  # same source ids in both
    real = TinyDataset("real", 10, scene=48)
    mixed = MixedDataset([syn_a, syn_b], real, 0.3, seed=0)
    ids = mixed.frame_ids()
    assert len(ids) == len(set(ids)) == 3 + 2 + 3 == len(mixed)
    assert ids[:5] == [
        "syn0:000001/000000",
        "syn0:000001/000001",
        "syn0:000001/000002",
        "syn1:000001/000000",
        "syn1:000001/000001",
    ]
    assert ids[5:] == ["real:" + i for i in mixed.selected_real_ids()]

    frame = mixed.load_frame("syn1:000001/000001")
    assert frame.frame_id == "syn1:000001/000001" and frame.im_id == 1 and frame.rgb[0, 0, 0] == 1
    assert syn_b.loaded == ["000001/000001"] and syn_a.loaded == []
    real_id = mixed.selected_real_ids()[0]
    frame = mixed[5]
    assert frame.frame_id == "real:" + real_id and frame.scene_id == 48
    assert frame.rgb[0, 0, 0] == real.frame_ids().index(real_id)
    assert mixed.is_real(ids[5]) and not mixed.is_real(ids[0])
    assert mixed.source_of(ids[5]) == (real, real_id)

    unused = next(i for i in real.frame_ids() if i not in mixed.selected_real_ids())
    with pytest.raises(KeyError, match="not in this MixedDataset"):
        mixed.load_frame("real:" + unused)  # a real frame outside the share must not leak in
    with pytest.raises(KeyError):
        mixed.load_frame("000001/000000")
    with pytest.raises(IndexError):
        mixed[len(mixed)]


def test_summary_info_and_models():
    syn, real = TinyDataset("syn", 4, obj_ids=(1,)), TinyDataset("real", 50, obj_ids=(1, 2))
    mixed = MixedDataset(syn, real, 0.1, seed=1)
    assert mixed.summary() == {
        "n_synthetic": 4,
        "n_real_total": 50,
        "n_real_used": 5,
        "share": 0.1,
        "mode": "subset",
        "seed": 1,
    }
    assert mixed.info is real.info
    assert sorted(mixed.models()) == [1, 2] and mixed.models()[1] is real.models()[1]
    only_syn = MixedDataset(syn, None, 0.0)
    assert only_syn.info is syn.info and len(only_syn) == 4 and only_syn.summary()["n_real_total"] == 0
    zero = MixedDataset(syn, real, 0.0)
    assert len(zero) == 4 and zero.info is real.info  # 0 % real: info and models still the real ones


def test_obj_id_and_model_mismatches_are_errors():
    real = TinyDataset("real", 5, obj_ids=(1, 2))
    with pytest.raises(ValueError, match=r"obj_ids \[3, 7\]"):
        MixedDataset(TinyDataset("syn", 2, obj_ids=(1, 3, 7)), real, 0.5)
    shifted = MixedDataset(TinyDataset("syn", 2, obj_ids=(1,), model_shift_m=0.01), real, 0.5)
    with pytest.raises(ValueError, match=r"different models for obj_ids 1 \(box centre 10.0 mm"):
        shifted.models()
    close = MixedDataset(TinyDataset("syn", 2, obj_ids=(1,), model_shift_m=0.001), real, 0.5)
    assert sorted(close.models()) == [1, 2]


def test_ratio_mode_weights_and_sampler():
    syn, real = TinyDataset("syn", 30), TinyDataset("real", 6)
    mixed = MixedDataset(syn, real, 0.25, mode="ratio")
    assert mixed.summary()["n_real_used"] == 6 and len(mixed) == 36
    w = mixed.sample_weights()
    np.testing.assert_allclose(w[:30], 0.75 / 30)
    np.testing.assert_allclose(w[30:], 0.25 / 6)
    assert w.sum() == pytest.approx(1.0)
    sampler = torch.utils.data.WeightedRandomSampler(w, 4000, generator=torch.Generator().manual_seed(0))
    drawn_real = np.mean([i >= 30 for i in sampler])
    assert abs(drawn_real - 0.25) < 0.03  # std of the fraction ~ 0.007
    subset = MixedDataset(syn, real, 0.5).sample_weights()
    np.testing.assert_allclose(subset, 1.0 / 33)
    with pytest.raises(ValueError, match="no synthetic frames"):
        MixedDataset([], real, 0.5, mode="ratio")
    with pytest.raises(ValueError, match="real has no frames"):
        MixedDataset(syn, TinyDataset("real", 0), 0.5, mode="ratio")


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"synthetic": "syn"}, TypeError, "synthetic must be a PoseDataset"),
        ({"synthetic": [object()]}, TypeError, r"synthetic\[0\] must be a PoseDataset"),
        ({"real": [1]}, TypeError, "real must be a PoseDataset or None"),
        ({"real_share": 10}, ValueError, r"real_share must lie in \[0, 1\].*got 10"),
        ({"real_share": float("nan")}, ValueError, "real_share must lie"),
        ({"real_share": True}, TypeError, "real_share must be a number"),
        ({"real_share": "0.1"}, TypeError, "real_share must be a number"),
        ({"real": None, "real_share": 0.1}, ValueError, "real_share must be 0 when real is None"),
        ({"synthetic": [], "real": None, "real_share": 0.0}, ValueError, "at least one dataset"),
        ({"mode": "mix"}, ValueError, "mode must be one of"),
        ({"seed": 1.5}, TypeError, "seed must be an int"),
        ({"seed": -1}, ValueError, "seed must be >= 0, got -1"),
    ],
)
def test_bad_arguments(kwargs, error, match):
    args = {"synthetic": TinyDataset("syn", 2), "real": TinyDataset("real", 3), "real_share": 0.1}
    args.update(kwargs)
    with pytest.raises(error, match=match):
        MixedDataset(**args)
