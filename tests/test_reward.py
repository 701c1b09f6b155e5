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


# --- the wheel-speed-gap penalty p_gap (not the paper's; off by default) --------------------------

GAP = RewardConfig(time_source="wall", w_gap=0.5)  # threshold gap_m_s = 1.5 m/s


@pytest.mark.parametrize(
    ("gap", "p_gap"),
    [
        (0.0, 0.0),
        (1.5, 0.0),  # at the threshold: nothing
        (2.25, 0.25),  # 0.5 · (2.25 − 1.5)/1.5 = 0.5 · 0.5
        (2.7, 0.4),  # 0.5 · 1.2/1.5 = 0.5 · 0.8
        (3.0, 0.5),  # twice the threshold: the full weight
        (9.0, 0.5),  # saturated
        (math.nan, 0.0),  # the check has no window yet
    ],
)
def test_gap_penalty_by_hand(gap: float, p_gap: float) -> None:
    reward, terms = racing_reward(PREV, _stats(wheel_v_gap=gap), GAP)
    assert terms["p_gap"] == pytest.approx(p_gap)
    # the paper's 0.93 (test_every_term_by_hand) less p_gap
    assert terms["total"] == pytest.approx(0.93 - p_gap)
    assert reward == pytest.approx(0.93 - p_gap)


def test_gap_penalty_threshold_and_clip() -> None:
    # gap_m_s = 1: 1.0 · (1.6 − 1)/1 = 0.6; the clip bounds the sum as before
    cfg = RewardConfig(time_source="wall", w_gap=1.0, gap_m_s=1.0)
    _, terms = racing_reward(PREV, _stats(wheel_v_gap=1.6), cfg)
    assert terms["p_gap"] == pytest.approx(0.6)
    bad = _stats(residual=0.25, icp_time_ms=100.0, n_match=50, wheel_v_gap=5.0)
    reward, terms = racing_reward(PREV, bad, RewardConfig(time_source="wall", w_gap=2.0))
    # r_res −0.2, r_ICP −0.4, r_ratio 0.125, p_low 0.5, p_gap 2 (saturated), r_const +0.1
    assert terms["p_gap"] == pytest.approx(2.0)
    assert terms["total"] == pytest.approx(-0.2 - 0.4 + 0.125 - 0.5 - 2.0 + 0.1)
    assert reward == -1.0
    # an invalid step stays −clip with every other term 0, p_gap included
    reward, terms = racing_reward(PREV, _stats(residual=math.nan, wheel_v_gap=5.0), GAP)
    assert reward == -1.0 and terms["invalid"] == 1.0 and terms["p_gap"] == 0.0


def test_default_leaves_every_reward_unchanged() -> None:
    # w_gap = 0 (the paper's reward): the same floats, bit for bit, whatever the gap says
    records = [
        (PREV, _stats()),
        (None, _stats()),
        (PREV, _stats(residual=0.25, icp_time_ms=100.0, n_match=50)),
        (None, _stats(n_down=0, n_match=0)),
        (PREV, _stats(residual=math.nan)),
    ]
    for cfg in (WALL, RewardConfig(), RewardConfig(time_source="wall", w_res=10.0, clip=0.5)):
        assert cfg.w_gap == 0.0 and cfg.gap_m_s == 1.5
        for prev, stats in records:
            base = racing_reward(prev, stats, cfg)
            for gap in (0.0, 2.0, 50.0, math.nan):
                got = racing_reward(prev, {**stats, "wheel_v_gap": gap}, cfg)
                assert got == base and got[1]["p_gap"] == 0.0
    # and with no wheel_v_gap at all nothing is refused
    assert racing_reward(PREV, _stats(), WALL)[1]["p_gap"] == 0.0


@pytest.mark.parametrize(
    ("key", "value"), [("w_gap", -0.1), ("w_gap", math.nan), ("gap_m_s", 0.0), ("gap_m_s", -1.5)]
)
def test_bad_gap_config_names_the_key(key: str, value: float) -> None:
    with pytest.raises(ConfigError, match=f"reward.{key}"):
        RewardConfig(**{key: value})  # type: ignore[arg-type]


def test_gap_penalty_without_the_gap_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"reward\.w_gap=0\.5.*'wheel_v_gap'"):
        racing_reward(PREV, _stats(), GAP)


def test_the_schema_names_the_gap_keys() -> None:
    from adaptive_slam.trainers.schemas import register_configs
    from hydra import compose, initialize_config_module
    from hydra.errors import ConfigCompositionException

    register_configs()
    with initialize_config_module("adaptive_slam.conf", version_base="1.3"):
        cfg = compose("config", overrides=["env=race"])
        assert cfg.reward.w_gap == 0.0 and cfg.reward.gap_m_s == 1.5  # off: the paper's reward
        assert cfg.env.reward.w_gap == 0.0  # the env's reward is the reward group's
        for key in ("w_gap", "gap_m_s"):
            with pytest.raises(ConfigCompositionException) as info:
                compose("config", overrides=["env=race", f"reward.{key}=abc"])
            assert f"reward.{key}" in f"{info.value} {info.value.__cause__}"


def test_gap_penalty_needs_along_track_before_any_work() -> None:
    from adaptive_slam.trainers.builders import validate
    from adaptive_slam.trainers.schemas import register_configs
    from hydra import compose, initialize_config_module

    from adaptive_slam.envs.factories import check_slam2d_param_env, make_slam2d_param_env
    from adaptive_slam.envs.race import check_race_env, make_race_env

    on = {"w_gap": 0.5, "gap_m_s": 1.5}
    with pytest.raises(ConfigError, match=r"^reward\.w_gap=0\.5: .*env\.along_track=true$"):
        check_race_env({"reward": on, "along_track": False})
    check_race_env({"reward": on, "along_track": True})
    check_race_env({"reward": {"w_gap": 0.0}, "along_track": False})
    with pytest.raises(ConfigError, match=r"reward\.w_gap=0\.5: .*env=race"):
        check_slam2d_param_env({"reward": on})
    # the factories refuse it first thing (no prior map surveyed, no scan simulated)
    with pytest.raises(ConfigError, match=r"reward\.w_gap.*along_track=True"):
        make_race_env(reward=RewardConfig(w_gap=0.5), map_cache="/nonexistent/never-built")
    with pytest.raises(ConfigError, match=r"reward\.w_gap"):
        make_slam2d_param_env(reward=RewardConfig(w_gap=0.5))
    # `train` refuses it in validate(), before the env is built
    register_configs()
    with initialize_config_module("adaptive_slam.conf", version_base="1.3"):
        cfg = compose("config", overrides=["env=race", "reward.w_gap=0.5"])
        with pytest.raises(ConfigError, match=r"reward\.w_gap=0\.5.*env\.along_track=true"):
            validate(cfg)
        validate(
            compose("config", overrides=["env=race", "reward.w_gap=0.5", "env.along_track=true"])
        )
