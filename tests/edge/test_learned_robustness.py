"""Learned parts fed out-of-range inputs: finite outputs or a clear refusal, never a NaN command.

The int8 SG-LSTM runtime (edge.predict.predictor.Int8Predictor), the GVO predictor adapters (edge.predict.registry)
and the controller that consumes them (edge.plan.gvo.Controller), on: positions 1 km away, histories
of one row and of zero rows, 500 entities, NaN / inf positions, and absurdly far positions.
"""

import numpy as np
import pytest

from edge.entities import PERSON_RADIUS_M, Entity, EntityError
from edge.paths import model_path
from edge.plan.gvo import Controller
from edge.plan.kinematics import RobotState
from edge.predict.predictor import MAX_ABS_POSITION_M, Int8Predictor
from edge.predict.registry import EdgeModelPredictor, make_predictor

MODEL = model_path("sg-lstm", "eth", "standard")
pytestmark = pytest.mark.skipif(not MODEL.is_file(), reason="the shipped int8 models are not in this checkout")


@pytest.fixture(scope="module")
def model() -> Int8Predictor:
    return Int8Predictor.load(MODEL)


def _walkers(n: int, rng: np.random.Generator, obs_len: int, origin=(0.0, 0.0), spread_m: float = 20.0):
    start = rng.uniform(-spread_m, spread_m, (n, 1, 2)) + np.asarray(origin)
    vel = rng.uniform(-1.0, 1.0, (n, 1, 2)) * 0.4  # metres per 0.4 s step
    return start + vel * np.arange(obs_len)[None, :, None]  # (n, obs_len, 2)


def _finite(*arrays) -> bool:
    return all(np.all(np.isfinite(a)) for a in arrays)


def test_one_kilometre_away_gives_the_same_prediction_shifted(model):
    rng = np.random.default_rng(0)
    obs = _walkers(12, rng, model.obs_len)
    labels = np.array([0, 0, 1, 1] + [-1] * 8)
    mean0, sigma0, rho0 = model.predict(obs, labels)
    shift = np.array([1000.0, -1000.0])
    mean1, sigma1, rho1 = model.predict(obs + shift, labels)
    assert _finite(mean1, sigma1, rho1)
    np.testing.assert_allclose(mean1 - shift, mean0, atol=2e-3)  # translation-invariant up to float32 offsets
    np.testing.assert_allclose(sigma1, sigma0, atol=1e-3)


def test_positions_beyond_the_odometry_range_are_refused_by_name(model):
    obs = _walkers(3, np.random.default_rng(1), model.obs_len) + 2 * MAX_ABS_POSITION_M
    with pytest.raises(ValueError, match="odometry origin"):
        model.predict(obs)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_positions_are_refused_naming_the_agent(model, bad):
    obs = _walkers(4, np.random.default_rng(2), model.obs_len)
    obs[2, 3, 0] = bad
    with pytest.raises(ValueError, match=r"agent\(s\) \[2\]"):
        model.predict(obs)


def test_zero_agents_and_wrong_history_lengths(model):
    mean, sigma, rho = model.predict(np.zeros((0, model.obs_len, 2)))
    assert mean.shape == (0, model.pred_len, 2) and sigma.shape == (0, model.pred_len, 2) and rho.shape[0] == 0
    for rows in (0, 1):
        with pytest.raises(ValueError, match="must be"):
            model.predict(np.zeros((3, rows, 2)))


def test_five_hundred_agents_and_stationary_or_coincident_ones_stay_finite(model):
    rng = np.random.default_rng(3)
    obs = _walkers(500, rng, model.obs_len, spread_m=30.0)
    obs[:50] = obs[:50, -1:, :]  # 50 standing still: zero displacements
    obs[50:60] = obs[50]  # 10 exactly on top of each other
    labels = rng.integers(-1, 40, 500)
    mean, sigma, rho = model.predict(obs, labels)
    assert mean.shape == (500, model.pred_len, 2) and _finite(mean, sigma, rho)
    assert np.all(sigma > 0) and np.all(np.abs(rho) < 1)


def _entity(k: int, history: np.ndarray) -> Entity:
    return Entity(k, "person", 1, history, PERSON_RADIUS_M, 10.0, 0.4)


def _controllers():
    return [
        ("cv", Controller(predictor=make_predictor("cv"))),
        ("sg-lstm", Controller(predictor=EdgeModelPredictor(str(MODEL)))),
    ]


@pytest.mark.parametrize("case", ["far_1km", "far_200km", "one_row", "five_hundred", "mixed"])
def test_controller_commands_stay_finite_on_out_of_range_entities(case):
    rng = np.random.default_rng(4)
    robot = RobotState(0.0, 0.0, 0.0, 0.5, 0.0, 10.0)
    if case == "far_1km":
        hist = _walkers(8, rng, 8, origin=(1000.0, 1000.0))
    elif case == "far_200km":  # a garbage track beyond what the predictor can represent, beside real ones
        hist = list(_walkers(8, rng, 8, spread_m=3.0)) + list(_walkers(1, rng, 8, origin=(2.0e5, 0.0)))
    elif case == "one_row":
        hist = _walkers(8, rng, 1, spread_m=3.0)
    elif case == "five_hundred":
        hist = _walkers(500, rng, 8, spread_m=25.0)
    else:
        hist = [h[: int(rng.integers(1, 9))] for h in _walkers(40, rng, 8, spread_m=5.0)]
    entities = [_entity(k, h) for k, h in enumerate(hist)]
    for name, ctl in _controllers():
        cmd = ctl.step(robot, entities, (10.0, 0.0))
        assert np.isfinite(cmd.speed_mps) and np.isfinite(cmd.steer_rad), name
        assert 0.0 <= cmd.speed_mps <= ctl.config.car.speed_max_mps
        assert abs(cmd.steer_rad) <= ctl.config.car.steer_max_rad + 1e-12


def test_entities_refuse_nan_and_empty_histories():
    with pytest.raises(EntityError, match="finite"):
        _entity(1, np.array([[0.0, 0.0], [np.nan, 1.0]]))
    with pytest.raises(EntityError, match="n_obs >= 1"):
        _entity(1, np.zeros((0, 2)))


def test_controller_refuses_a_non_finite_robot_state_with_a_stop():
    for name, ctl in _controllers():
        cmd = ctl.step(RobotState(np.nan, 0.0, 0.0, 0.5, 0.0, 10.0), [], (10.0, 0.0))
        assert cmd.speed_mps == 0.0 and np.isfinite(cmd.steer_rad), name
        assert ctl.debug.mode == "invalid_input"
