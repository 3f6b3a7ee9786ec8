"""uni6d.metrics.accuracy: FFB6D/YCB-Video VOCap reference values, hand cases, errors."""

from __future__ import annotations

import numpy as np
import pytest

from uni6d.metrics import accuracy_curve, accuracy_within, auc, auc_exact


@pytest.fixture(scope="module")
def ref(reference):
    with np.load(reference / "auc.npz") as z:
        return {k: z[k] for k in z.files}


def test_reference_ffb6d_auc_and_exact_area(ref):
    n = int(ref["n_arrays"])
    assert n == 30
    for j in range(n):
        d = ref[f"d_{j:02d}"]
        name = str(ref["names"][j])
        assert auc(d, 0.1) == pytest.approx(ref["ffb6d_auc_percent"][j], abs=1e-5), name
        assert auc(d) / 100 == pytest.approx(ref["ffb6d_auc_fraction"][j], abs=1e-7), name
        assert auc_exact(d, 0.1) == pytest.approx(ref["exact_area_fraction"][j], abs=1e-12), name


def test_reference_closed_form_vocap(ref):
    # MANIFEST §2: VOCap = exact_area + d_max / (0.1 n), d_max the largest distance <= 0.1.
    for j in range(int(ref["n_arrays"])):
        d = ref[f"d_{j:02d}"]
        kept = d[d <= 0.1]
        expected = 0.0 if kept.size == 0 else 100 * (auc_exact(d) + kept.max() / (0.1 * d.size))
        assert auc(d) == pytest.approx(expected, abs=1e-5), str(ref["names"][j])


def test_auc_hand_cases():
    # right-endpoint crediting: one distance anywhere in [0, 0.1] gives 100 %
    assert auc([0.06]) == 100.0
    assert auc([0.1]) == 100.0  # kept: only d > 0.1 (strictly) becomes inf
    assert auc([np.nextafter(0.1, 1.0)]) == 0.0
    assert auc([0.0, 0.0, 0.0]) == 100.0
    assert auc([np.inf, np.inf]) == 0.0
    # [0.02, 0.04]: exact area (0.8 + 0.6) / 2 = 0.7, plus 0.04 / (0.1 * 2) = 0.2
    assert auc([0.02, 0.04]) == pytest.approx((0.7 + 0.2) * 100, abs=1e-5)
    # a miss halves the accuracy: [0.05, inf] -> 0.5 / 2 + 0.05 / 0.2
    assert auc([0.05, np.inf]) == pytest.approx((0.25 + 0.25) * 100, abs=1e-5)
    # NaN counts as a miss, like inf
    assert auc([0.05, np.nan]) == auc([0.05, np.inf])
    # a finite error above the range counts as a miss too
    assert auc([0.05, 0.3]) == auc([0.05, np.inf])
    # another range: [0.01] within max 0.02 -> exact 0.5 + 0.01 / 0.02 = 1.0
    assert auc([0.01, np.inf], max_distance=0.02) == pytest.approx((0.25 + 0.25) * 100, abs=1e-5)


def test_auc_exact_hand_cases():
    assert auc_exact([0.06]) == pytest.approx(0.4, abs=1e-15)
    assert auc_exact([0.0, 0.05, 0.1, 0.2, np.inf, np.nan]) == pytest.approx((1 + 0.5 + 0 + 0 + 0 + 0) / 6, abs=1e-15)
    assert auc_exact([0.01], max_distance=0.02) == pytest.approx(0.5, abs=1e-15)


def test_inputs_are_not_modified():
    d = np.array([0.05, 0.3, np.nan])
    before = d.copy()
    auc(d)
    auc_exact(d)
    accuracy_within(d, 0.1)
    np.testing.assert_array_equal(d, before)


def test_accuracy_within_strict_and_per_sample():
    d = np.array([0.01, 0.02, 0.03, np.inf, np.nan])
    assert accuracy_within(d, 0.02) == pytest.approx(1 / 5)  # strict: 0.02 is not < 0.02
    assert accuracy_within(d, 0.025) == pytest.approx(2 / 5)
    thr = 0.1 * np.array([0.05, 0.3, 0.2, 1.0, 1.0])  # 0.1 x per-sample diameter
    assert accuracy_within(d, thr) == pytest.approx(1 / 5)  # only 0.02 < 0.03; misses never count
    assert accuracy_within(d, np.inf) == pytest.approx(3 / 5)


def test_accuracy_curve():
    d = np.array([0.0, 0.02, 0.02, 0.05, np.inf])
    thr, acc = accuracy_curve(d, max_distance=0.1, num_thresholds=11)
    np.testing.assert_allclose(thr, np.arange(11) * 0.01, atol=1e-15)
    # empirical CDF, d <= t: at t = 0.02 both tied values count
    np.testing.assert_allclose(acc, [1, 1, 3, 3, 3, 4, 4, 4, 4, 4, 4] / np.float64(5))
    # the mean of a fine curve tends to the exact area
    rng = np.random.default_rng(0)
    d = np.concatenate([rng.uniform(0, 0.15, 500), [np.inf] * 20])
    _, acc = accuracy_curve(d, num_thresholds=20001)
    assert np.trapezoid(acc, dx=1 / 20000) == pytest.approx(auc_exact(d), abs=1e-3)


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.array([]), "at least one value"),
        (np.zeros((2, 2)), r"shape \(N,\)"),
        (np.array([0.1, -0.01]), ">= 0"),
    ],
)
def test_distance_errors(bad, match):
    for fn in (auc, auc_exact):
        with pytest.raises(ValueError, match=match):
            fn(bad)
    with pytest.raises(ValueError, match=match):
        accuracy_within(bad, 0.1)


def test_argument_errors():
    with pytest.raises(TypeError, match="numeric"):
        auc(np.array(["a"]))
    for bad in (0.0, -0.1, np.inf):
        with pytest.raises(ValueError, match="max_distance must be a positive"):
            auc([0.01], max_distance=bad)
    with pytest.raises(ValueError, match="threshold must be a scalar or have the shape"):
        accuracy_within([0.01, 0.02], np.array([0.1, 0.1, 0.1]))
    with pytest.raises(ValueError, match="threshold must be >= 0 metres and not NaN"):
        accuracy_within([0.01], -0.1)
    with pytest.raises(ValueError, match="threshold must be >= 0 metres and not NaN"):
        accuracy_within([0.01], np.nan)
    with pytest.raises(ValueError, match="num_thresholds must be >= 2"):
        accuracy_curve([0.01], num_thresholds=1)
