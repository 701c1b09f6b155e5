"""The racing paper's reward on hand-computed stats records (every sum written out)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from adaptive_slam.envs.reward import TERM_KEYS, RewardConfig, calibrate_cost_to_ms, racing_reward
from adaptive_slam.errors import ConfigError

WALL = RewardConfig(time_source="wall")  # paper constants: w_res 1, 20 ms, 0.005, N_low 100


def _stats(**overrides: object) -> dict[str, object]:
    stats: dict[str, object] = {
        "icp_time_ms": 8.0,
        "compute_cost": 4000.0,
        "residual": 0.03,
        "n_down": 400,
        "n_match": 300,
        "iterations": 10,
        "constrainability": np.array([1.0, 0.8, 1.0]),
        "hessian_eigenvalues": np.array([1.0, 2.0, 3.0]),
        "healthy": True,
    }
    stats.update(overrides)
    return stats


PREV = _stats(residual=0.05, constrainability=np.array([1.0, 0.5, 1.0]))


def test_every_term_by_hand() -> None:
    reward, terms = racing_reward(PREV, _stats(), WALL)
    # r_res = 0.05 − 0.03 = 0.02; r_ICP = 0.005·(20 − 8) = 0.06; r_ratio = 300/400 = 0.75;
    # p_low = 0 (300 ≥ 100); r_const = (0 + 0.3 + 0)/3 = 0.1; total = 0.02 + 0.06 + 0.75 + 0.1
    assert terms["r_res"] == pytest.approx(0.02)
    assert terms["r_icp"] == pytest.approx(0.06)
    assert terms["r_ratio"] == pytest.approx(0.75)
    assert terms["p_low"] == 0.0
    assert terms["r_const"] == pytest.approx(0.1)
    assert terms["t_icp_ms"] == pytest.approx(8.0)
    assert terms["total"] == pytest.approx(0.93)
    assert reward == pytest.approx(0.93) and terms["reward"] == reward
    assert terms["invalid"] == 0.0
    assert set(terms) == set(TERM_KEYS) and all(isinstance(v, float) for v in terms.values())


def test_compute_cost_time_source() -> None:
    # T = 4000 · 0.002 = 8 ms: the same reward as the wall-clock 8 ms
    reward, terms = racing_reward(PREV, _stats(), RewardConfig(cost_to_ms=0.002))
    assert terms["t_icp_ms"] == pytest.approx(8.0)
    assert reward == pytest.approx(0.93)
    # T = 4000 · 0.005 = 20 ms: r_ICP = 0.005·(20 − 20) = 0, reward 0.02 + 0.75 + 0.1 = 0.87
    reward, terms = racing_reward(PREV, _stats(icp_time_ms=1e9), RewardConfig(cost_to_ms=0.005))
    assert terms["r_icp"] == pytest.approx(0.0)
    assert reward == pytest.approx(0.87)


def test_clip_both_ends() -> None:
    # worse in every way: r_res = 0.05 − 0.25 = −0.2, r_ICP = 0.005·(20 − 100) = −0.4,
    # r_ratio = 50/400 = 0.125, p_low = 0.5 (50 < 100), r_const = (0 − 0.3 − 0.6)/3 = −0.3
    bad = _stats(
        residual=0.25, icp_time_ms=100.0, n_match=50, constrainability=np.array([1.0, 0.2, 0.4])
    )
    reward, terms = racing_reward(PREV, bad, WALL)
    assert terms["total"] == pytest.approx(-0.2 - 0.4 + 0.125 - 0.5 - 0.3)  # −1.275
    assert reward == -1.0
    # w_res = 10: 10·0.02 + 0.06 + 0.75 + 0.1 = 1.11 → 1
    reward, terms = racing_reward(PREV, _stats(), RewardConfig(time_source="wall", w_res=10.0))
    assert terms["total"] == pytest.approx(1.11)
    assert reward == 1.0
    # a custom bound
    reward, _ = racing_reward(PREV, _stats(), RewardConfig(time_source="wall", clip=0.5))
    assert reward == 0.5


def test_first_step_has_no_difference_terms() -> None:
    reward, terms = racing_reward(None, _stats(), WALL)
    assert terms["r_res"] == 0.0 and terms["r_const"] == 0.0
    assert reward == pytest.approx(0.06 + 0.75)  # r_ICP + r_ratio


def test_no_points_after_downsampling() -> None:
    # n_down = 0: r_ratio = 0, and 0 matches < N_low: p_low = 0.5 → 0.06 + 0 − 0.5 = −0.44
    reward, terms = racing_reward(None, _stats(n_down=0, n_match=0), WALL)
    assert terms["r_ratio"] == 0.0 and terms["p_low"] == 0.5
    assert reward == pytest.approx(-0.44)


def test_negative_time_counts_as_zero() -> None:
    _, terms = racing_reward(None, _stats(icp_time_ms=-3.0), WALL)
    assert terms["r_icp"] == pytest.approx(0.005 * 20.0)  # max(T, 0) = 0


def test_six_dimensional_score_uses_one_sixth() -> None:
    prev = _stats(residual=0.03, constrainability=np.full(6, 0.5))
    now = _stats(constrainability=np.array([0.5, 0.5, 0.5, 0.5, 0.5, 1.1]))
    _, terms = racing_reward(prev, now, WALL)
    assert terms["r_const"] == pytest.approx(0.6 / 6)


@pytest.mark.parametrize(
    "bad",
    [
        {"residual": math.nan},
        {"icp_time_ms": math.inf},
        {"n_match": math.nan},
        {"constrainability": np.array([1.0, math.nan, 1.0])},
    ],
)
def test_non_finite_stats_are_an_invalid_step(bad: dict[str, object]) -> None:
    reward, terms = racing_reward(PREV, _stats(**bad), WALL)
    assert reward == -1.0 and terms["reward"] == -1.0
    assert terms["invalid"] == 1.0
    assert terms["r_ratio"] == 0.0


def test_missing_key_is_invalid_and_unused_time_key_is_ignored() -> None:
    stats = _stats()
    del stats["residual"]
    assert racing_reward(None, stats, WALL)[1]["invalid"] == 1.0
    # the wall-clock reward never reads compute_cost
    _, terms = racing_reward(None, _stats(compute_cost=math.inf), WALL)
    assert terms["invalid"] == 0.0


def test_invalid_previous_record_counts_as_absent() -> None:
    _, terms = racing_reward(_stats(residual=math.nan), _stats(), WALL)
    assert terms["invalid"] == 0.0 and terms["r_res"] == 0.0 and terms["r_const"] == 0.0


@pytest.mark.parametrize(
    ("key", "value"),
    [("time_source", "gpu"), ("clip", 0.0), ("cost_to_ms", -1.0), ("n_low", -1.0)],
)
def test_bad_config_names_the_key(key: str, value: object) -> None:
    with pytest.raises(ConfigError, match=key):
        RewardConfig(**{key: value})  # type: ignore[arg-type]


def test_calibrate_cost_to_ms() -> None:
    # 2 ms for 1000 units, 4 ms for 2000: slope 0.002 ms per unit; NaN and zero cost ignored
    records = [
        {"compute_cost": 1000.0, "icp_time_ms": 2.0},
        {"compute_cost": 2000.0, "icp_time_ms": 4.0},
        {"compute_cost": 0.0, "icp_time_ms": 1.0},
        {"compute_cost": 1000.0, "icp_time_ms": math.nan},
    ]
    assert calibrate_cost_to_ms(records) == pytest.approx(0.002)
    with pytest.raises(ConfigError):
        calibrate_cost_to_ms([])
