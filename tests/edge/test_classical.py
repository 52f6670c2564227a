"""Classical predictors and ADE/FDE: hand-computed toy tracks, then the reference numbers on real data."""

import numpy as np
import pytest

from edge.predict.classical import predict_cv, predict_linear, predict_static
from edge.predict.metrics import displacement_errors
from training.predictors.evaluate import evaluate


def test_ade_fde_by_hand():
    truth = np.array([[[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]])
    pred = np.array([[[1.0, 0.0], [2.0, 3.0], [3.0, 4.0]]])  # errors 0, 3, 4
    ade, fde = displacement_errors(pred, truth)
    assert ade[0] == pytest.approx(7.0 / 3.0) and fde[0] == pytest.approx(4.0)
    with pytest.raises(ValueError, match="must both be"):
        displacement_errors(pred[:, :2], truth)


def test_static_and_cv_by_hand():
    obs = np.array([[[0.0, 0.0], [1.0, 0.5], [2.0, 1.0]]])
    np.testing.assert_allclose(predict_static(obs, 2), [[[2.0, 1.0], [2.0, 1.0]]])
    np.testing.assert_allclose(predict_cv(obs, 3), [[[3.0, 1.5], [4.0, 2.0], [5.0, 2.5]]])


def test_cv_uses_only_the_last_two_points():
    obs = np.array([[[9.0, 9.0], [0.0, 0.0], [1.0, 0.0]]])
    np.testing.assert_allclose(predict_cv(obs, 1), [[[2.0, 0.0]]])


def test_linear_least_squares_by_hand():
    # y = 0, 1, 0, 1 at t = 0..3: slope 1/5, intercept 0.5 - 0.2 * 1.5 = 0.2; x is exactly 2t
    obs = np.array([[[0.0, 0.0], [2.0, 1.0], [4.0, 0.0], [6.0, 1.0]]])
    pred = predict_linear(obs, 2)
    np.testing.assert_allclose(pred, [[[8.0, 1.0], [10.0, 1.2]]], atol=1e-12)


def test_predictors_reject_bad_shapes():
    with pytest.raises(ValueError, match="at least 2 observed"):
        predict_cv(np.zeros((3, 1, 2)), 4)
    with pytest.raises(ValueError, match=r"\(n, obs_len, 2\)"):
        predict_static(np.zeros((3, 4)), 4)


def test_reference_values_on_real_splits():
    std = evaluate(["cv", "linear"], "standard")["results"]
    assert std["cv"]["mean"]["ade"] == pytest.approx(0.520, abs=0.002)
    assert std["cv"]["mean"]["fde"] == pytest.approx(1.141, abs=0.002)
    assert std["cv"]["eth"]["ade"] == pytest.approx(0.995, abs=0.002)
    assert std["cv"]["eth"]["fde"] == pytest.approx(2.234, abs=0.002)
    assert std["linear"]["mean"]["ade"] == pytest.approx(0.616, abs=0.002)
    assert std["linear"]["mean"]["fde"] == pytest.approx(1.234, abs=0.002)
    paper = evaluate(["cv"], "paper")["results"]
    assert paper["cv"]["mean"]["ade"] == pytest.approx(0.206, abs=0.002)
    assert paper["cv"]["mean"]["fde"] == pytest.approx(0.384, abs=0.002)
