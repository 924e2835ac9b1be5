"""Label quality: coverage over every label, errors where ground truth (and the model's depth) exist."""

import numpy as np
import pytest

from mvsself.eval.label_metrics import LabelledView, label_quality
from mvsself.io import write_pfm


def _pfm(path, values):
    write_pfm(path, np.asarray(values, np.float32))
    return path


def test_label_quality_counts_coverage_everywhere_and_errors_on_the_shared_pixels(tmp_path):
    # 2x2 maps; 0 = none. View a: three labels, ground truth on all four pixels, the model nowhere on one.
    label_a = _pfm(tmp_path / "la.pfm", [[10, 20], [30, 0]])
    gt_a = _pfm(tmp_path / "ga.pfm", [[11, 20], [26, 5]])
    model_a = _pfm(tmp_path / "ma.pfm", [[10, 0], [30, 5]])
    # view b: no ground truth, one label of four: counts for coverage only
    label_b = _pfm(tmp_path / "lb.pfm", [[7, 0], [0, 0]])
    views = [LabelledView(label_a, gt_a, model_a), LabelledView(label_b)]
    quality = label_quality(views, thresholds=(2.0, 4.0))
    # compared where label, ground truth and model all have a depth: pixels (0, 0) and (1, 0)
    assert quality["coverage"] == pytest.approx(4 / 8)
    assert quality["abs_err"] == pytest.approx((1 + 4) / 2)  # label - gt: -1, +4
    assert quality["median_bias"] == pytest.approx(1.5)
    assert quality["within_2"] == 0.5 and quality["within_4"] == 1.0
    assert quality["model_abs_err"] == pytest.approx((1 + 4) / 2)  # the model: 10 vs 11, 30 vs 26
    assert quality["model_within_2"] == 0.5
    without_model = label_quality([LabelledView(label_a, gt_a)], thresholds=(2.0,))
    assert without_model["abs_err"] == pytest.approx((1 + 0 + 4) / 3)  # pixel (0, 1) too
    assert not any(key.startswith("model_") for key in without_model)
    assert label_quality([LabelledView(label_b)], thresholds=(2.0,)) == {"coverage": 0.25}


def test_label_quality_splits_the_errors_at_the_truth_s_depth_edges(tmp_path):
    gt = np.full((8, 16), 100.0)
    gt[:, 8:] = 200.0  # a jump between columns 7 and 8: columns 5-10 lie within 2 pixels of it
    near = np.zeros_like(gt, bool)
    near[:, 5:11] = True
    label = np.where(near, gt - 3.0, gt + 1.0)
    quality = label_quality([LabelledView(_pfm(tmp_path / "l.pfm", label), _pfm(tmp_path / "g.pfm", gt))], (2.0,))
    assert quality["edges/median_bias"] == -3.0 and quality["edges/within_2"] == 0.0
    assert quality["interior/median_bias"] == 1.0 and quality["interior/abs_err"] == 1.0
    assert quality["abs_err"] == pytest.approx((6 * 3 + 10 * 1) / 16)
