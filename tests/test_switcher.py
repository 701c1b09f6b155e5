"""The rule-based adaptive front-end: each signal, the threshold's direction, the hold
(hysteresis), the IMU window and bad settings refused."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from adaptive_slam.errors import ConfigError
from adaptive_slam.lidar.switcher import RuleSwitcher

LIGHT = {"voxel_size_m": 3.0}
HEAVY = {"voxel_size_m": 1.0}


class FakeLocalizer:
    """Records the parameter sets the rule applies (the real localizer's ``set_params``
    contract: keyword values, returns the applied ones)."""

    def __init__(self) -> None:
        self.calls: list[dict[str, float]] = []

    def set_params(self, **values: float) -> dict[str, float]:
        self.calls.append(values)
        return values


def stats(c: list[float], planar: list[float] | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {"constrainability": np.array(c)}
    if planar is not None:
        out["all_planar_diagonal"] = np.array(planar)
    return out


def test_paper_score_rule_switches_with_hold() -> None:
    rule = RuleSwitcher(LIGHT, HEAVY, signal="paper_min_ct", threshold=0.3, hold_scans=2)
    loc = FakeLocalizer()
    low = stats([1, 1, 1, 0.2, 0.5, 1])
    high = stats([1, 1, 1, 0.6, 0.5, 1])
    seq = [None, high, low, high, high, high, high]
    for i, st in enumerate(seq):
        rule(loc, st, i)  # type: ignore[arg-type]
    # light first; heavy from the low scan for it and two more; light again after
    assert loc.calls == [LIGHT, HEAVY, LIGHT]
    assert rule.n_heavy == 3 and rule.n_scans == 7


def test_planar_rule_reads_the_all_planar_diagonal() -> None:
    rule = RuleSwitcher(LIGHT, HEAVY, signal="planar_cx", threshold=0.01, hold_scans=0)
    weak = stats([1] * 6, planar=[5, 5, 5, 0.05, 20, 100])  # c_x = 0.0005
    strong = stats([1] * 6, planar=[5, 5, 5, 5.0, 20, 100])  # c_x = 0.05
    assert rule.value(weak, 0) == pytest.approx(0.0005)
    assert rule.risky(rule.value(weak, 0)) and not rule.risky(rule.value(strong, 0))


def test_imu_rule_averages_the_last_scan_period() -> None:
    imu_t = np.arange(0.0, 2.0, 0.01)
    acc_x = np.where(imu_t >= 1.0, -12.0, 0.3)  # braking from t = 1 s
    scans = np.arange(0.0, 2.0, 0.1)
    rule = RuleSwitcher(
        LIGHT,
        HEAVY,
        signal="imu_accel",
        threshold=2.0,
        hold_scans=0,
        scan_times=scans,
        imu_times=imu_t,
        imu_acc_x=acc_x,
    )
    assert rule.value(None, 5) == pytest.approx(0.3)
    assert rule.value(None, 15) == pytest.approx(12.0)
    loc = FakeLocalizer()
    for i in range(len(scans)):
        rule(loc, None, i)
    assert loc.calls[0] == LIGHT and loc.calls[1] == HEAVY
    assert rule.n_heavy == len(scans) - 11  # scans 11..19: their window lies in the braking


def test_none_never_switches_and_bad_settings_are_refused() -> None:
    rule = RuleSwitcher(LIGHT, HEAVY, signal="none")
    loc = FakeLocalizer()
    for i in range(5):
        rule(loc, stats([0] * 6), i)
    assert loc.calls == [LIGHT] and rule.n_heavy == 0
    with pytest.raises(ConfigError, match="signal must be one of"):
        RuleSwitcher(LIGHT, HEAVY, signal="eigen")
    with pytest.raises(ConfigError, match="hold_scans"):
        RuleSwitcher(LIGHT, HEAVY, signal="none", hold_scans=-1)
    with pytest.raises(ConfigError, match="imu_accel needs"):
        RuleSwitcher(LIGHT, HEAVY, signal="imu_accel")


class ParamsLocalizer(FakeLocalizer):
    def __init__(self) -> None:
        super().__init__()
        self.params: dict[str, float] = {}

    def set_params(self, **values: float) -> dict[str, float]:
        self.params.update(values)
        return super().set_params(**values)


def test_rate_limited_moves_one_step_per_scan() -> None:
    light = {"voxel_size_m": 3.0, "max_range_m": 40.0}
    heavy = {"voxel_size_m": 1.0, "max_range_m": 120.0}
    rule = RuleSwitcher(
        light, heavy, signal="paper_min_ct", threshold=0.5, hold_scans=100, rate_limited=True
    )
    loc = ParamsLocalizer()
    low = stats([1, 1, 1, 0.1, 1, 1])
    rule(loc, None, 0)  # type: ignore[arg-type]
    assert loc.params == light
    for i in range(1, 5):
        rule(loc, low, i)  # type: ignore[arg-type]
    # four scans toward heavy: voxel steps 0.25, range steps 5 m (PARAM_SPACE)
    assert loc.params["voxel_size_m"] == pytest.approx(2.0)
    assert loc.params["max_range_m"] == pytest.approx(60.0)
    for i in range(5, 40):
        rule(loc, low, i)  # type: ignore[arg-type]
    assert loc.params == pytest.approx(heavy)


def test_rules_combine_with_or() -> None:
    rule = RuleSwitcher(
        LIGHT,
        HEAVY,
        signal="paper_cy",
        threshold=0.3,
        hold_scans=0,
        also=(("planar_info_y", 1.0),),
    )
    calm = stats([1, 1, 1, 0.5, 0.6, 1]) | {"all_planar_information": np.array([0.1, 30.0, 9.0])}
    open_field = calm | {"all_planar_information": np.array([0.1, 0.02, 9.0])}
    lateral = stats([1, 1, 1, 0.5, 0.2, 1]) | {"all_planar_information": np.array([0, 30.0, 9])}
    assert not rule.any_risky(calm, 0)
    assert rule.any_risky(open_field, 0) and rule.any_risky(lateral, 0)
    with pytest.raises(ConfigError, match="signal must be one of"):
        RuleSwitcher(LIGHT, HEAVY, signal="none", also=(("lidar_magic", 1.0),))


class MovingLocalizer(FakeLocalizer):
    """A fake localizer whose estimate (``pose``) moves at a constant 30 m/s along x."""

    def __init__(self) -> None:
        super().__init__()
        self.pose = np.eye(4)

    def step_to(self, t: float) -> None:
        self.pose = np.eye(4)
        self.pose[0, 3] = 30.0 * t


def test_imu_speed_gap_rule_reads_the_estimated_track() -> None:
    # the car brakes at 6 m/s² from the start; the estimate keeps 30 m/s (constant velocity):
    # after two windows of 5 scans the gap is 3 m/s, past a 1 m/s threshold
    scans = np.arange(0.0, 3.0, 0.1)
    imu_t = np.arange(0.0, 3.0, 0.01)
    rule = RuleSwitcher(
        LIGHT,
        HEAVY,
        signal="imu_dv_gap",
        threshold=1.0,
        hold_scans=0,
        scan_times=scans,
        imu_times=imu_t,
        imu_acc_x=np.full(len(imu_t), -6.0),
    )
    loc = MovingLocalizer()
    heavy_from = None
    for i, t in enumerate(scans[:15]):
        rule(loc, None, i)  # type: ignore[arg-type]
        if heavy_from is None and rule.n_heavy:
            heavy_from = i
            assert rule.value(None, i) == pytest.approx(3.0)
        loc.step_to(float(t))
    # scans 0..10 stepped before the call at index 11: the first full pair of windows
    assert heavy_from == 11 and loc.calls == [LIGHT, HEAVY]
    other = MovingLocalizer()  # re-initialised after a failed lap: the history starts afresh
    rule(other, None, 15)  # type: ignore[arg-type]
    assert np.isnan(rule.value(None, 15))


def test_track_signals_need_their_sensors() -> None:
    with pytest.raises(ConfigError, match="imu_dv_gap needs"):
        RuleSwitcher(LIGHT, HEAVY, signal="imu_dv_gap", threshold=1.0)
    with pytest.raises(ConfigError, match="wheel_v_gap needs"):
        RuleSwitcher(LIGHT, HEAVY, signal="none", also=(("wheel_v_gap", 1.0),))
