"""uni6d.losses (rt, abc, depth, total): hand values, the numpy metrics as oracles, symmetries, gradcheck, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from uni6d.geometry import random_rotations
from uni6d.losses import (
    LAMBDA0_MAIN_TEXT,
    abc_loss,
    depth_loss,
    lambda0_schedule,
    normals_valid,
    pad_symmetries,
    rt_loss,
    total_loss,
)
from uni6d.metrics import add, add_s
from uni6d.models.pose.output import decode_translation, encode_translation, masked_centroid
from uni6d.models3d import symmetry_transformations

F64 = torch.float64


def t64(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, dtype=np.float64))


def rot_z(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def random_poses(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    R = random_rotations(n, seed, dtype=F64)
    t = torch.randn(n, 3, generator=g, dtype=F64) * 0.1 + torch.tensor([0.0, 0.0, 0.8], dtype=F64)
    return R, t


def compose_gt(R_gt, t_gt, R_s, t_s):
    """The GT pose composed with a model self-transform: (R* R_s, R* t_s + T*)."""
    return R_gt @ R_s, (R_gt @ t_s[..., None]).squeeze(-1) + t_gt


# --- symmetric test objects -------------------------------------------------------------
CYL_STEP = 0.5  # n = ceil(pi / 0.5) = 7 rotations about z


def cylinder() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """21 points on 3 rings at the 7 angles of the discretised z symmetry (an invariant set)."""
    R_s, t_s = symmetry_transformations({"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}, CYL_STEP)
    n = R_s.shape[0]
    ang = 0.3 + np.arange(n) * 2 * np.pi / n
    pts = [np.stack([0.04 * np.cos(ang), 0.04 * np.sin(ang), np.full(n, z)], 1) for z in (-0.05, 0.0, 0.06)]
    return t64(np.concatenate(pts)), t64(R_s), t64(t_s)


BOX_CENTRE = np.array([0.01, -0.02, 0.03])
BOX_HALF = np.array([0.03, 0.05, 0.07])


def box() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """An off-centre box: 8 corners + 12 edge midpoints + centre (21 points), with the three
    180-degree flips about the axes through its centre as BOP discrete symmetries (t != 0)."""
    syms = []
    for diag in ((1, -1, -1), (-1, 1, -1), (-1, -1, 1)):
        T = np.eye(4)
        T[:3, :3] = np.diag(diag)
        T[:3, 3] = BOX_CENTRE - np.diag(diag) @ BOX_CENTRE
        syms.append(T.reshape(-1).tolist())
    R_s, t_s = symmetry_transformations({"symmetries_discrete": syms})
    signs = np.array([[x, y, z] for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1)])
    keep = (np.abs(signs).sum(1) >= 2) | (np.abs(signs).sum(1) == 0)  # corners, edge midpoints, centre
    pts = BOX_CENTRE + signs[keep] * BOX_HALF
    return t64(pts), t64(R_s), t64(t_s)


# ========================================================================================
# rt_loss
# ========================================================================================
class TestRtLoss:
    def test_zero_at_gt(self):
        pts, R_s, t_s = box()
        R, t = random_poses(3, 0)
        assert torch.equal(rt_loss(pts, R, t, R, t, reduction="none"), torch.zeros(3, dtype=F64))
        assert rt_loss(pts, R, t, R, t, R_s, t_s).item() == 0.0
        assert rt_loss(pts, R, t, R, t, use_nearest=True).item() == 0.0

    def test_pure_translation_offset(self):
        pts, _, _ = box()
        R, t = random_poses(2, 1)
        d = torch.tensor([0.03, 0.04, 0.0], dtype=F64)  # |d| = 0.05
        out = rt_loss(pts, R, t + d, R, t, reduction="none")
        assert torch.allclose(out, torch.full((2,), 0.05, dtype=F64), atol=1e-15)

    def test_half_turn_two_points(self):
        # Rz(pi) maps (x, y, z) -> (-x, -y, z): p1 = (0.1, 0, 0) moves 2 * 0.1, p2 = (0, 0.3, 0.2)
        # moves 2 * 0.3; the mean is (0.2 + 0.6) / 2 = 0.4.
        pts = t64([[0.1, 0.0, 0.0], [0.0, 0.3, 0.2]])
        R_pred, R_gt = t64(rot_z(math.pi))[None], torch.eye(3, dtype=F64)[None]
        t = t64([[0.0, 0.0, 1.0]])
        assert rt_loss(pts, R_pred, t, R_gt, t).item() == pytest.approx((2 * 0.1 + 2 * 0.3) / 2, abs=1e-15)

    def test_matches_numpy_add(self):
        g = torch.Generator().manual_seed(3)
        pts = torch.randn(40, 3, generator=g, dtype=F64) * 0.05
        R_p, t_p = random_poses(5, 4)
        R_g, t_g = random_poses(5, 5)
        ours = rt_loss(pts, R_p, t_p, R_g, t_g, reduction="none").numpy()
        ref = add(pts.numpy(), R_p.numpy(), t_p.numpy(), R_g.numpy(), t_g.numpy())
        np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-9)
        # per-item points (B, N, 3) give the same, and "mean"/"sum" reduce it
        per_item = rt_loss(pts.expand(5, -1, -1), R_p, t_p, R_g, t_g, reduction="none").numpy()
        np.testing.assert_allclose(per_item, ref, rtol=0, atol=1e-12)
        assert rt_loss(pts, R_p, t_p, R_g, t_g).item() == pytest.approx(ref.mean(), abs=1e-12)
        assert rt_loss(pts, R_p, t_p, R_g, t_g, reduction="sum").item() == pytest.approx(ref.sum(), abs=1e-12)

    @pytest.mark.parametrize("make", [cylinder, box], ids=["cylinder", "box"])
    def test_invariant_to_listed_symmetries(self, make):
        pts, R_s, t_s = make()
        S = R_s.shape[0]
        R_g, t_g = random_poses(1, 6)
        R_g, t_g = R_g.expand(S, -1, -1), t_g.expand(S, -1)
        R_p, t_p = compose_gt(R_g, t_g, R_s, t_s)  # prediction = GT o symmetry s, one per item
        with_sym = rt_loss(pts, R_p, t_p, R_g, t_g, R_s, t_s, reduction="none")
        without = rt_loss(pts, R_p, t_p, R_g, t_g, reduction="none")
        assert torch.all(with_sym < 1e-12)
        assert without[0] < 1e-12 and torch.all(without[1:] > 0.01)  # entry 0 is the identity
        # ADD-S mode on the invariant point set: also ~0
        assert torch.all(rt_loss(pts, R_p, t_p, R_g, t_g, use_nearest=True, reduction="none") < 1e-12)

    def test_closest_equivalent_is_the_minimum(self):
        pts, R_s, t_s = box()
        R_p, t_p = random_poses(3, 7)
        R_g, t_g = random_poses(3, 8)
        ours = rt_loss(pts, R_p, t_p, R_g, t_g, R_s, t_s, reduction="none")
        per_sym = torch.stack(
            [rt_loss(pts, R_p, t_p, *compose_gt(R_g, t_g, R_s[s], t_s[s]), reduction="none") for s in range(4)], 1
        )
        assert torch.allclose(ours, per_sym.min(1).values, atol=1e-15)
        assert torch.all(per_sym.min(1).values < per_sym[:, 0])  # the symmetry made a difference here

    def test_nearest_matches_add_s_direction(self):
        g = torch.Generator().manual_seed(9)
        pts = torch.randn(30, 3, generator=g, dtype=F64) * t64([0.08, 0.02, 0.01])  # anisotropic
        R_p, t_p = random_poses(4, 10)
        R_g, t_g = random_poses(4, 11)
        ours = rt_loss(pts, R_p, t_p, R_g, t_g, use_nearest=True, reduction="none").numpy()
        a = (pts.numpy(), R_p.numpy(), t_p.numpy(), R_g.numpy(), t_g.numpy())
        gt_to_pred = add_s(*a)
        pred_to_gt = add_s(a[0], a[3], a[4], a[1], a[2])  # roles swapped: the other direction
        np.testing.assert_allclose(ours, gt_to_pred, rtol=0, atol=1e-9)
        assert np.max(np.abs(ours - pred_to_gt)) > 1e-4

    def test_variable_symmetries_per_item(self):
        (p_box, R_box, t_box), (p_cyl, R_cyl, t_cyl) = box(), cylinder()
        pts = torch.stack([p_box, p_box, p_cyl])  # (3, 21, 3)
        R_g, t_g = random_poses(3, 12)
        R_p, t_p = random_poses(3, 13)
        sym_R, sym_t = [R_box, None, R_cyl], [t_box, None, t_cyl]
        from_list = rt_loss(pts, R_p, t_p, R_g, t_g, sym_R, sym_t, reduction="none")
        R_pad, t_pad = pad_symmetries(sym_R, sym_t, dtype=F64)
        assert R_pad.shape == (3, 7, 3, 3) and t_pad.shape == (3, 7, 3)
        assert torch.equal(R_pad[1], torch.eye(3, dtype=F64).expand(7, 3, 3))  # None -> identity only
        assert torch.equal(R_pad[0, 4:], torch.eye(3, dtype=F64).expand(3, 3, 3)) and not t_pad[0, 4:].any()
        padded = rt_loss(pts, R_p, t_p, R_g, t_g, R_pad, t_pad, reduction="none")
        alone = [
            rt_loss(pts[b], R_p[b : b + 1], t_p[b : b + 1], R_g[b : b + 1], t_g[b : b + 1], s_R, s_t)
            for b, (s_R, s_t) in enumerate(zip(sym_R, sym_t))
        ]
        assert torch.allclose(from_list, torch.stack(alone), atol=1e-15)
        assert torch.allclose(padded, from_list, atol=1e-15)
        # numpy sets (as models3d returns them) are accepted too
        np_list = rt_loss(
            pts,
            R_p,
            t_p,
            R_g,
            t_g,
            [R_box.numpy(), None, R_cyl.numpy()],
            [t_box.numpy(), None, t_cyl.numpy()],
            reduction="none",
        )
        assert torch.allclose(np_list, from_list, atol=1e-15)

    def test_padded_search_stops_at_each_items_set(self):
        """On the CPU a padded batch is searched per item's own set (plus one identity): its loss
        and gradient are those of the search over every row."""
        from uni6d.losses.rt import _argmin_symmetry, _symmetry_lengths

        (p_box, R_box, t_box), (p_cyl, R_cyl, t_cyl) = box(), cylinder()
        pts = torch.stack([p_box, p_box, p_cyl])
        R_pad, t_pad = pad_symmetries([R_box, None, R_cyl], [t_box, None, t_cyl], dtype=F64)
        assert _symmetry_lengths(R_pad, t_pad).tolist() == [5, 1, 7]
        R_g, t_g = random_poses(3, 12)
        _, t_p = random_poses(3, 13)
        # near a non-identity equivalent (box row 2, cylinder row 3), so the search matters
        R_p = R_g @ torch.stack([R_box[2], torch.eye(3, dtype=F64), R_cyl[3]]) @ t64(rot_z(0.05))
        R_p.requires_grad_()
        t_p.requires_grad_()
        loss = rt_loss(pts, R_p, t_p, R_g, t_g, R_pad, t_pad, reduction="sum")
        best = _argmin_symmetry(pts, R_p.detach(), t_p.detach(), R_g, t_g, R_pad, t_pad)  # every row
        assert best.tolist() == [2, 0, 3]
        rows = torch.arange(3)
        R_ref, t_ref = compose_gt(R_g, t_g, R_pad[rows, best], t_pad[rows, best])
        moved = pts @ R_p.transpose(-1, -2) + t_p[:, None] - (pts @ R_ref.transpose(-1, -2) + t_ref[:, None])
        full = moved.norm(dim=-1).mean(-1).sum()
        assert torch.allclose(loss, full, atol=1e-15)
        ours = torch.autograd.grad(loss, (R_p, t_p), retain_graph=True)
        for a, b in zip(ours, torch.autograd.grad(full, (R_p, t_p))):
            assert torch.allclose(a, b, atol=1e-15)

    def test_use_nearest_per_item(self):
        pts, R_s, t_s = box()
        R_p, t_p = random_poses(3, 14)
        R_g, t_g = random_poses(3, 15)
        flags = torch.tensor([True, False, True])
        mixed = rt_loss(pts, R_p, t_p, R_g, t_g, R_s, t_s, use_nearest=flags, reduction="none")
        near = rt_loss(pts, R_p, t_p, R_g, t_g, use_nearest=True, reduction="none")
        sym = rt_loss(pts, R_p, t_p, R_g, t_g, R_s, t_s, reduction="none")
        assert torch.allclose(mixed, torch.where(flags, near, sym), atol=1e-15)
        assert not torch.allclose(near, sym)

    def test_empty_batch_and_dtype(self):
        pts, R_s, t_s = box()
        R, t = random_poses(0, 16)
        out = rt_loss(pts, R, t, R, t, R_s, t_s)
        assert out.shape == () and out.item() == 0.0
        assert rt_loss(pts, R, t, R, t, reduction="none").shape == (0,)
        R1, t1 = random_poses(2, 17)
        half = rt_loss(pts.half(), R1.half(), t1.half(), R1.half(), (t1 + 0.01).half())
        assert half.dtype == torch.float32

    @pytest.mark.parametrize("mode", ["symmetries", "nearest", "plain"])
    def test_gradcheck(self, mode):
        pts, R_s, t_s = box()
        pts = pts[::3].clone()  # 7 points
        R_g, t_g = random_poses(2, 18)
        R_p, t_p = random_poses(2, 19)
        kw = {"symmetries": dict(sym_R=R_s, sym_t=t_s), "nearest": dict(use_nearest=True), "plain": {}}[mode]
        R_p.requires_grad_(True)
        t_p.requires_grad_(True)
        p = pts.clone().requires_grad_(True)
        assert torch.autograd.gradcheck(lambda R, t, x: rt_loss(x, R, t, R_g, t_g, **kw), (R_p, t_p, p))

    def test_errors(self):
        pts, R_s, t_s = box()
        R, t = random_poses(2, 20)
        with pytest.raises(ValueError, match="points"):
            rt_loss(pts[:, :2], R, t, R, t)
        with pytest.raises(ValueError, match="points"):
            rt_loss(pts.expand(3, -1, -1), R, t, R, t)
        with pytest.raises(ValueError, match="points"):
            rt_loss(pts[:0], R, t, R, t)
        with pytest.raises(ValueError, match="R_pred"):
            rt_loss(pts, R[0], t, R, t)
        with pytest.raises(ValueError, match="R_gt"):
            rt_loss(pts, R, t, R[:1], t)
        with pytest.raises(ValueError, match="t_gt"):
            rt_loss(pts, R, t, R, t[:, None])
        with pytest.raises(TypeError, match="t_pred"):
            rt_loss(pts, R, t.numpy(), R, t)
        with pytest.raises(ValueError, match="sym_R"):
            rt_loss(pts, R, t, R, t, R_s[:, :2])
        with pytest.raises(ValueError, match="sym_R"):
            rt_loss(pts, R, t, R, t, R_s.expand(3, -1, -1, -1))
        with pytest.raises(ValueError, match="sym_t"):
            rt_loss(pts, R, t, R, t, R_s, t_s[:2])
        with pytest.raises(ValueError, match="sym_t"):
            rt_loss(pts, R, t, R, t, None, t_s)
        with pytest.raises(ValueError, match="one entry per batch item"):
            rt_loss(pts, R, t, R, t, [R_s])
        with pytest.raises(ValueError, match=r"sym_t\[0\]"):
            rt_loss(pts, R, t, R, t, [R_s, None], [t_s[:1], None])
        with pytest.raises(ValueError, match="use_nearest"):
            rt_loss(pts, R, t, R, t, use_nearest=torch.tensor([True]))
        with pytest.raises(TypeError, match="use_nearest"):
            rt_loss(pts, R, t, R, t, use_nearest=torch.tensor([1, 0]))
        with pytest.raises(ValueError, match="reduction"):
            rt_loss(pts, R, t, R, t, reduction="avg")


# ========================================================================================
# abc_loss, depth_loss
# ========================================================================================
def abc_case():
    """B = 2, 3 x 2 x 2 maps; item 0 sees two pixels, item 1 none (and is NaN elsewhere)."""
    target = torch.zeros(2, 3, 2, 2, dtype=F64)
    pred = torch.zeros(2, 3, 2, 2, dtype=F64)
    pred[0, :, 0, 0] = t64([0.1, -0.2, 0.3])  # |.| summed: 0.6
    pred[0, :, 1, 1] = t64([0.0, 0.4, 0.0])  # 0.4
    pred[0, :, 0, 1] = 5.0  # outside the mask
    pred[1] = float("nan")
    mask = torch.zeros(2, 2, 2, dtype=torch.bool)
    mask[0, 0, 0] = mask[0, 1, 1] = True
    return pred, target, mask


class TestAbcLoss:
    def test_hand_values_and_empty_item(self):
        pred, target, mask = abc_case()
        per_item = abc_loss(pred, target, mask, reduction="none")
        assert per_item.tolist() == pytest.approx([(0.6 + 0.4) / 2, 0.0], abs=1e-15)
        # "mean" averages over the items with a non-empty mask: the empty one is not counted
        assert abc_loss(pred, target, mask).item() == pytest.approx(0.5, abs=1e-15)
        assert abc_loss(pred, target, mask[:, None]).item() == pytest.approx(0.5, abs=1e-15)
        # a float mask is a weight: (1 * 0.6 + 0.25 * 0.4) / 1.25
        w = mask.to(F64)
        w[0, 1, 1] = 0.25
        assert abc_loss(pred, target, w, reduction="none")[0].item() == pytest.approx(0.7 / 1.25, abs=1e-15)

    def test_empty_masks_are_finite(self):
        pred, target, mask = abc_case()
        pred = pred.clone().requires_grad_(True)
        loss = abc_loss(pred, target, torch.zeros_like(mask))
        assert loss.item() == 0.0
        loss = abc_loss(pred, target, mask)
        loss.backward()
        assert torch.isfinite(loss) and torch.isfinite(pred.grad).all()
        assert not pred.grad[1].any() and not pred.grad[0, :, 0, 1].any()
        empty = abc_loss(torch.zeros(0, 3, 2, 2), torch.zeros(0, 3, 2, 2), torch.zeros(0, 2, 2, dtype=torch.bool))
        assert empty.item() == 0.0

    def test_gradcheck(self):
        g = torch.Generator().manual_seed(21)
        pred = torch.randn(2, 3, 3, 3, generator=g, dtype=F64, requires_grad=True)
        target = torch.randn(2, 3, 3, 3, generator=g, dtype=F64)
        mask = torch.rand(2, 3, 3, generator=g) > 0.4
        assert torch.autograd.gradcheck(lambda p: abc_loss(p, target, mask), (pred,))

    def test_errors(self):
        pred, target, mask = abc_case()
        with pytest.raises(ValueError, match="pred"):
            abc_loss(pred[:, :2], target[:, :2], mask)
        with pytest.raises(ValueError, match="target"):
            abc_loss(pred, target[:, :, :1], mask)
        with pytest.raises(ValueError, match="mask"):
            abc_loss(pred, target, mask[:1])
        with pytest.raises(ValueError, match="mask"):
            abc_loss(pred, target, mask[:, :1])
        with pytest.raises(TypeError, match="mask"):
            abc_loss(pred, target, mask.numpy())
        with pytest.raises(TypeError, match="pred"):
            abc_loss(pred.long(), target, mask)


class TestDepthLoss:
    def test_channel_subset_hand_values(self):
        # K = 2 (say D and nz), 1 x 3 maps, pixels 0 and 2 masked
        pred = t64([[[[0.10, 9.0, 0.30]], [[-0.5, 9.0, -1.0]]]])  # (1, 2, 1, 3)
        target = t64([[[[0.00, 0.0, 0.00]], [[-1.0, 0.0, -1.0]]]])
        mask = torch.tensor([[[True, False, True]]])
        d_mean = (0.10 + 0.30) / 2
        n_mean = (0.5 + 0.0) / 2
        assert depth_loss(pred, target, mask).item() == pytest.approx(d_mean + n_mean, abs=1e-15)
        assert depth_loss(pred, target, mask, channel_weights=[2.0, 0.5]).item() == pytest.approx(
            2 * d_mean + 0.5 * n_mean, abs=1e-15
        )
        assert depth_loss(pred, target, mask, channel_weights=torch.tensor([0.0, 1.0])).item() == pytest.approx(
            n_mean, abs=1e-15
        )
        # all six channels with the same per-pixel errors reduce like abc_loss (3 + 3 channels)
        six_p, six_t = pred[:, [0, 0, 0, 1, 1, 1]], target[:, [0, 0, 0, 1, 1, 1]]
        assert depth_loss(six_p, six_t, mask).item() == pytest.approx(
            abc_loss(six_p[:, :3], six_t[:, :3], mask).item() + abc_loss(six_p[:, 3:], six_t[:, 3:], mask).item(),
            abs=1e-15,
        )

    def test_invalid_normals_are_masked_per_channel(self):
        # channels D, nx, ny, nz; the normal target at pixel 1 is 0 = invalid
        target = torch.zeros(1, 4, 1, 2, dtype=F64)
        target[0, 1:, 0, 0] = t64([0.0, 0.0, -1.0])
        pred = torch.zeros(1, 4, 1, 2, dtype=F64)
        pred[0, 0] = t64([[0.2, 0.4]])  # depth errors 0.2, 0.4
        pred[0, 1:, 0, 0] = t64([0.1, 0.0, -0.9])  # normal errors 0.1 + 0.1 at pixel 0
        pred[0, 1:, 0, 1] = 7.0  # against an invalid normal target
        mask = torch.ones(1, 1, 2, dtype=torch.bool)
        nv = normals_valid(target[:, 1:])
        assert nv.shape == (1, 3, 1, 2) and nv[..., 0].all() and not nv[..., 1].any()
        valid = torch.cat([torch.ones(1, 1, 1, 2, dtype=torch.bool), nv], dim=1)
        out = depth_loss(pred, target, mask, valid=valid)
        assert out.item() == pytest.approx((0.2 + 0.4) / 2 + 0.1 + 0.1, abs=1e-15)
        # a mask-wide (B, 1, h, w) valid also broadcasts; without valid the 7s count
        assert depth_loss(pred, target, mask, valid=torch.ones(1, 1, 1, 2, dtype=torch.bool)).item() > 10

    def test_empty_mask_item_and_all_invalid_channel(self):
        pred = torch.full((2, 2, 2, 2), float("nan"), dtype=F64)
        pred[0] = 1.0
        target = torch.zeros(2, 2, 2, 2, dtype=F64)
        mask = torch.zeros(2, 2, 2, dtype=torch.bool)
        mask[0] = True
        valid = torch.ones(2, 2, 2, 2, dtype=torch.bool)
        valid[0, 1] = False  # channel 1 of item 0 has no valid pixel: contributes 0
        assert depth_loss(pred, target, mask, valid=valid, reduction="none").tolist() == [1.0, 0.0]
        assert depth_loss(pred, target, mask, valid=valid).item() == 1.0
        assert depth_loss(pred, target, torch.zeros_like(mask)).item() == 0.0

    def test_gradcheck(self):
        g = torch.Generator().manual_seed(22)
        pred = torch.randn(2, 4, 3, 3, generator=g, dtype=F64, requires_grad=True)
        target = torch.randn(2, 4, 3, 3, generator=g, dtype=F64)
        mask = torch.rand(2, 1, 3, 3, generator=g) > 0.3
        valid = torch.rand(2, 4, 3, 3, generator=g) > 0.2
        fn = lambda p: depth_loss(p, target, mask, channel_weights=[1.0, 2.0, 0.5, 1.0], valid=valid)  # noqa: E731
        assert torch.autograd.gradcheck(fn, (pred,))

    def test_errors(self):
        pred, target = torch.zeros(1, 2, 3, 3), torch.zeros(1, 2, 3, 3)
        mask = torch.ones(1, 3, 3, dtype=torch.bool)
        with pytest.raises(ValueError, match="target"):
            depth_loss(pred, target[:, :1], mask)
        with pytest.raises(ValueError, match="channel_weights"):
            depth_loss(pred, target, mask, channel_weights=[1.0])
        with pytest.raises(ValueError, match="channel_weights"):
            depth_loss(pred, target, mask, channel_weights=[1.0, -1.0])
        with pytest.raises(ValueError, match="valid"):
            depth_loss(pred, target, mask, valid=torch.ones(1, 3, 3, 3, dtype=torch.bool))
        with pytest.raises(TypeError, match="valid"):
            depth_loss(pred, target, mask, valid=torch.ones(1, 2, 3, 3))
        with pytest.raises(ValueError, match="mask"):
            depth_loss(pred, target, mask[:, :2])
        with pytest.raises(ValueError, match="reduction"):
            depth_loss(pred, target, mask, reduction="max")
        with pytest.raises(ValueError, match="pred"):
            depth_loss(pred[0], target[0], mask)


# ========================================================================================
# lambda0 schedule, total loss
# ========================================================================================
class TestSchedule:
    @pytest.mark.parametrize(
        "epoch, value",
        [(0, 1.0), (14, 1.0), (15, 5.0), (24, 5.0), (25, 10.0), (34, 10.0), (35, 20.0), (39, 20.0), (100, 20.0)],
    )
    def test_supplement(self, epoch, value):
        out = lambda0_schedule(epoch)
        assert out == value and isinstance(out, float)

    @pytest.mark.parametrize(
        "epoch, value", [(0, 1.0), (18, 1.0), (19, 5.0), (28, 5.0), (29, 20.0), (36, 20.0), (37, 50.0), (39, 50.0)]
    )
    def test_main_text(self, epoch, value):
        # 1 in the 1-based epochs [1, 20), 5 in [20, 30), 20 in [30, 38), 50 in [38, 40]
        assert lambda0_schedule(epoch, *LAMBDA0_MAIN_TEXT) == value
        assert lambda0_schedule(epoch, milestones=(19, 29, 37), values=(1, 5, 20, 50)) == value

    def test_errors(self):
        with pytest.raises(ValueError, match="epoch"):
            lambda0_schedule(-1)
        with pytest.raises(TypeError, match="epoch"):
            lambda0_schedule(1.5)
        with pytest.raises(TypeError, match="epoch"):
            lambda0_schedule(True)
        with pytest.raises(ValueError, match="strictly increasing"):
            lambda0_schedule(3, milestones=(25, 15, 35))
        with pytest.raises(ValueError, match="strictly increasing"):
            lambda0_schedule(3, milestones=(15, 15, 35))
        with pytest.raises(ValueError, match="values"):
            lambda0_schedule(3, values=(1, 5, 10))
        with pytest.raises(ValueError, match="values"):
            lambda0_schedule(3, values=(1, 5, 10, float("nan")))
        with pytest.raises(ValueError, match="milestones"):
            lambda0_schedule(3, milestones=(-1, 15, 35))


class TestTotalLoss:
    def test_weighted_sum_and_logged_terms(self):
        x = torch.tensor(1.0, dtype=F64, requires_grad=True)
        terms = {"rt": 2.0 * x, "abc": 3.0 * x, "depth": 5.0 * x}
        loss, logged = total_loss(terms, {"rt": lambda0_schedule(15), "abc": 1.0, "depth": 1.0, "unused": 7.0})
        assert loss.item() == 5.0 * 2 + 3 + 5
        assert set(logged) == {"loss", "rt", "abc", "depth"} and logged["loss"] is loss
        assert [logged[k].item() for k in ("rt", "abc", "depth")] == [2.0, 3.0, 5.0]
        assert not any(logged[k].requires_grad for k in ("rt", "abc", "depth"))
        loss.backward()
        assert x.grad.item() == 5.0 * 2 + 3 + 5

    def test_errors(self):
        one = torch.tensor(1.0)
        with pytest.raises(ValueError, match="depth"):
            total_loss({"rt": one, "depth": one}, {"rt": 1.0})
        with pytest.raises(TypeError, match="abc"):
            total_loss({"abc": torch.ones(2)}, {"abc": 1.0})
        with pytest.raises(TypeError, match="terms"):
            total_loss({}, {})
        with pytest.raises(ValueError, match="loss"):
            total_loss({"loss": one}, {"loss": 1.0})
        with pytest.raises(TypeError, match="lambdas"):
            total_loss({"rt": one}, {"rt": "1"})


# ========================================================================================
# translation parametrisation
# ========================================================================================
def plane_crop():
    """A 4 x 5 crop of a plane Z = 0.8 m with X = 0.01 u, Y = 0.02 v; the mask is rows 1-2,
    columns 1-3, with a depth hole at (1, 2). Item 1 has an empty mask."""
    v, u = torch.meshgrid(torch.arange(4, dtype=F64), torch.arange(5, dtype=F64), indexing="ij")
    xyz = torch.stack([0.01 * u, 0.02 * v, torch.full_like(u, 0.8)])
    xyz[:, 1, 2] = 0.0  # missing depth -> XYZ 0
    xyz = torch.stack([xyz, xyz])
    mask = torch.zeros(2, 4, 5, dtype=torch.bool)
    mask[0, 1:3, 1:4] = True
    return xyz, mask


class TestTranslation:
    def test_masked_centroid_hand_value(self):
        xyz, mask = plane_crop()
        centroid, ok = masked_centroid(xyz, mask)
        # valid pixels (v, u): (1,1), (1,3), (2,1), (2,2), (2,3)
        us, vs = [1, 3, 1, 2, 3], [1, 1, 2, 2, 2]
        expected = [0.01 * sum(us) / 5, 0.02 * sum(vs) / 5, 0.8]
        assert centroid[0].tolist() == pytest.approx(expected, abs=1e-15)
        assert ok.tolist() == [True, False]
        assert centroid[1].tolist() == [0.0, 0.0, 0.0]  # documented fallback, no NaN
        assert torch.equal(masked_centroid(xyz, mask[:, None].float())[0], centroid)

    def test_round_trip(self):
        xyz, mask = plane_crop()
        centroid, _ = masked_centroid(xyz, mask)
        t = t64([[0.02, 0.03, 0.85], [-0.1, 0.05, 1.2]])
        for mode in ("absolute", "centroid_residual"):
            target = encode_translation(mode, t, centroid)
            assert torch.allclose(decode_translation(mode, target, centroid), t, atol=1e-15)
        assert torch.equal(encode_translation("absolute", t), t)
        assert torch.allclose(encode_translation("centroid_residual", t, centroid), t - centroid)

    def test_gradcheck_decode(self):
        t_out = torch.randn(3, 3, dtype=F64, requires_grad=True)
        c = torch.randn(3, 3, dtype=F64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda a, b: decode_translation("centroid_residual", a, b), (t_out, c))
        assert torch.autograd.gradcheck(lambda a: decode_translation("absolute", a), (t_out,))

    def test_errors(self):
        t = torch.zeros(2, 3)
        with pytest.raises(ValueError, match="mode"):
            decode_translation("relative", t)
        with pytest.raises(ValueError, match="mode"):
            encode_translation("relative", t)
        with pytest.raises(ValueError, match="centroid"):
            decode_translation("centroid_residual", t)
        with pytest.raises(ValueError, match="centroid"):
            decode_translation("centroid_residual", t, torch.zeros(3, 3))
        with pytest.raises(ValueError, match="t_out"):
            decode_translation("absolute", torch.zeros(2, 2))
        xyz, mask = plane_crop()
        with pytest.raises(ValueError, match="xyz"):
            masked_centroid(xyz[:, :2], mask)
        with pytest.raises(ValueError, match="mask"):
            masked_centroid(xyz, mask[:, :3])
