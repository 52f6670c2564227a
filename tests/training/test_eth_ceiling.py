"""`sgnav ceiling` (how far below CV eth allows) and the floor study of `sgnav bench predictors`."""

import dataclasses

import numpy as np
import pytest

from edge.predict.classical import predict_cv
from training.data.protocols import get_protocol, sample_windows
from training.studies.bench_predictors import floor_study, load_or_init, one_window_set
from training.studies.eth_ceiling import eth_halves, format_report, linear_oracle, main, study
from training.studies.scenes_synthetic import synthetic_scene


def test_linear_oracle_works_in_the_heading_frame_and_least_ade_beats_least_squares_in_sample():
    rng = np.random.default_rng(0)
    n, obs_len, pred_len = 60, 5, 5
    heading = rng.uniform(-np.pi, np.pi, n)
    speed = rng.uniform(0.2, 1.5, n)  # metres per step
    fwd = np.stack([np.cos(heading), np.sin(heading)], -1)[:, None, :]
    left = np.stack([-np.sin(heading), np.cos(heading)], -1)[:, None, :]
    t_obs, k = np.arange(obs_len, dtype=float)[None, :, None], np.arange(1, pred_len + 1, dtype=float)[None, :, None]
    obs = rng.normal(size=(n, 1, 2)) * 5 + speed[:, None, None] * t_obs * fwd
    # after the window everyone drifts 0.1 m per step to their left whatever their speed: linear (with a
    # constant) in the heading frame, not in the world frame
    fut = obs[:, -1:] + speed[:, None, None] * k * fwd + 0.1 * k * left
    ws = dataclasses.replace(one_window_set(obs, np.full(n, -1), pred_len), fut_m=fut)
    for objective in ("mse", "ade"):
        np.testing.assert_allclose(linear_oracle(ws, objective), fut, atol=1e-4)
    assert np.abs(predict_cv(obs, pred_len) - fut).max() > 0.4
    with pytest.raises(ValueError, match="objective"):
        linear_oracle(ws, "l1")
    # real eth windows, in-sample: least squares is the squared-error optimum, least ADE the ADE optimum
    (half, _) = eth_halves()
    real = sample_windows([half], get_protocol("paper"))
    mse = lambda p: float(np.square(p - real.fut_m).sum(-1).mean())  # noqa: E731
    ade = lambda p: float(np.linalg.norm(p - real.fut_m, axis=-1).mean())  # noqa: E731
    lsq, lade, cv = linear_oracle(real, "mse"), linear_oracle(real, "ade"), predict_cv(real.obs_m, 5)
    assert mse(lsq) <= mse(cv) and mse(lsq) <= mse(lade)
    assert ade(lade) < ade(lsq) < ade(cv)


def test_eth_halves_split_the_test_file_at_its_middle_frame():
    a, b = eth_halves()
    assert a.frames[-1] < b.frames[0] and abs(a.frames.size - b.frames.size) <= 1
    assert a.positions_m.shape[1:] == b.positions_m.shape[1:] and a.dt_s == b.dt_s == 10.0 / 15.0


def test_study_pools_both_folds_with_cv_on_the_same_samples(capsys):
    doc = study(["lstm"], "paper", ["eth"], max_steps=2, log=lambda *_: None)
    lsq, lin, row = doc["rows"]
    assert lin["ade"] < lsq["ade"] and lsq["kind"] == "linear fit, least squares"
    assert lin["samples"] == doc["eth_test_samples"] and lin["cv_ade"] == pytest.approx(doc["cv"]["ade"])
    assert doc["cv"]["ade"] == pytest.approx(0.411, abs=5e-4)  # the README's CV on eth, paper protocol
    folds = row["folds"]
    assert len(folds) == 2 and row["samples"] == sum(f["samples"] for f in folds) <= doc["eth_test_samples"]
    pooled_cv = sum(f["cv_ade"] * f["samples"] for f in folds) / row["samples"]
    assert row["cv_ade"] == pytest.approx(pooled_cv)
    assert row["ade_over_cv"] == pytest.approx(row["ade"] / row["cv_ade"])
    assert doc["paper_claim"]["ade_over_cv"] == pytest.approx(0.35 / doc["cv"]["ade"])
    assert "paper claim" in format_report(doc)
    with pytest.raises(ValueError, match="unknown variant"):
        main(["--variants", "nope"])


def test_floor_study_reports_the_common_floor_for_the_target_ratio():
    nets = {m: load_or_init(m, "paper", "zara1") for m in ("lstm", "s-lstm", "sg-lstm")}
    dense = []
    for seed in (1, 2):
        obs, labels = synthetic_scene(12, 5, seed=seed)
        dense.append(one_window_set(obs, labels, 5))
    st = floor_study(nets, dense, reps=2)
    m = st["p50_ms"]
    assert set(m) == {"s-lstm", "sg-lstm", "s-lstm floor", "sg-lstm floor", "lstm floor"}
    assert all(v > 0 for v in m.values())
    above_s, above_sg = m["s-lstm"] - m["s-lstm floor"], m["sg-lstm"] - m["sg-lstm floor"]
    f = st["common_floor_for_0.6_ms"]
    assert (above_sg + f) == pytest.approx(0.6 * (above_s + f))
    assert st["sg_over_s_above_floor"] == pytest.approx(above_sg / above_s)
