"""The racing paper's reward (Sec. II-B) from two consecutive stats records of any pipeline.

    r_t = clip(w_res·r_res + r_ICP + r_ratio − p_low − p_gap + r_const, −1, 1)

with r_res = ρ_{t−1} − ρ_t (the residual improvement), r_ICP = k_icp·(budget − max(T_t, 0)) (the
paper: 0.005·(20 − max(T_t^ICP, 0)), T in milliseconds), r_ratio = n_match / n_down (0 when
n_down = 0), p_low = P_low when n_match < N_low (else 0) and r_const = (1/k)·Σ_i (c_{t,i} −
c_{t−1,i}) over the k entries of the constrainability score (the paper's 1/6 for k = 6). The
stats keys are the common schema of :data:`adaptive_slam.pipeline.STATS_KEYS`.

p_gap is not the paper's: an optional penalty on a ground-truth-free failure precursor, the
wheel-speed gap ``wheel_v_gap`` (the race env's ``along_track`` checks), off by default
(``w_gap = 0``: p_gap = 0 and every reward is the paper's, bit for bit).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np

from adaptive_slam.config_build import (
    FINITE,
    NON_NEGATIVE,
    POSITIVE,
    check_domains,
    domains,
    enum_value,
)
from adaptive_slam.errors import ConfigError


class TimeSource(str, Enum):
    """Where the reward's ICP time T comes from: the measured ``icp_time_ms`` (``wall``) or the
    pipeline's compute-cost model (``compute_cost``)."""

    wall = "wall"
    compute_cost = "compute_cost"


#: The stats key the p_gap term reads (the race env's ``along_track`` wheel-speed check, m/s).
GAP_KEY = "wheel_v_gap"

#: Keys of the terms record of :func:`racing_reward`, in order.
TERM_KEYS: tuple[str, ...] = (
    "r_res",
    "r_icp",
    "r_ratio",
    "p_low",
    "p_gap",
    "r_const",
    "t_icp_ms",
    "total",
    "reward",
    "invalid",
)


@domains(
    w_res=FINITE,
    icp_budget_ms=FINITE,
    k_icp=FINITE,
    n_low=NON_NEGATIVE,
    p_low=FINITE,
    cost_to_ms=NON_NEGATIVE,
    clip=POSITIVE,
    w_gap=NON_NEGATIVE,
    gap_m_s=POSITIVE,
)
@dataclass(frozen=True)
class RewardConfig:
    """Weights and constants of :func:`racing_reward`.

    ``w_res``: weight of the residual improvement. ``icp_budget_ms`` and ``k_icp``: the time term
    k_icp·(budget − T) (the paper: 20 ms and 0.005). ``n_low`` / ``p_low``: the penalty P_low
    when fewer than N_low correspondences are matched (the paper gives no values; 100 suits a 3D
    scan, a 2D environment sets its own). ``time_source``: T is the measured ``icp_time_ms``
    (``"wall"``, the paper) or ``compute_cost × cost_to_ms`` (``"compute_cost"``, the default:
    the same run gives the same rewards on any machine and under any load); ``cost_to_ms`` is the
    pipeline's calibration in milliseconds per unit of compute cost (see
    :func:`calibrate_cost_to_ms`). ``clip``: the reward bound (the paper: 1).

    ``w_gap`` / ``gap_m_s`` (not the paper's; ``w_gap = 0``, the default, switches it off): the
    penalty p_gap = w_gap · min(max(g − gap_m_s, 0) / gap_m_s, 1) on the wheel-speed gap g
    (``stats['wheel_v_gap']``, m/s; NaN, "not available yet", costs nothing). A ramp rather than
    a step: the gap crosses the threshold on many scans that do not fail (false-positive rate
    0.18 at 1.5 m/s, BENCHMARKS §9, session 10), so a gap just past it costs little, and the
    critic sees a penalty that grows with the gap up to the full w_gap at twice the threshold
    (3 m/s by default; a diverging estimate's gap of 5–10 m/s costs no more, so one bad scan
    cannot outweigh the rest of the terms). The default threshold 1.5 m/s is session 10's
    (Youden J on IMS, seed 0). With ``w_gap > 0`` the pipeline must report ``wheel_v_gap``
    (the race env with ``env.along_track=true``); :func:`check_gap_source` refuses it otherwise.
    """

    w_res: float = 1.0
    icp_budget_ms: float = 20.0
    k_icp: float = 0.005
    n_low: float = 100.0
    p_low: float = 0.5
    time_source: TimeSource | str = TimeSource.compute_cost
    cost_to_ms: float = 1.0
    clip: float = 1.0
    w_gap: float = 0.0
    gap_m_s: float = 1.5

    def __post_init__(self) -> None:
        source = enum_value(TimeSource, self.time_source, "reward.time_source")
        object.__setattr__(self, "time_source", source)
        check_domains(self, "reward")


def check_gap_source(w_gap: Any, has_gap: bool, how: str = "env.along_track=true") -> None:
    """Refuse (:class:`ConfigError` naming ``reward.w_gap``) a wheel-speed-gap penalty on an env
    whose pipeline does not report ``wheel_v_gap``; ``how`` says what would provide it."""
    if float(w_gap or 0.0) > 0.0 and not has_gap:
        raise ConfigError(
            f"reward.w_gap={w_gap}: the wheel-speed-gap penalty reads the stats' {GAP_KEY!r}, "
            f"which needs {how}"
        )


def gap_penalty(gap: float, cfg: RewardConfig) -> float:
    """p_gap = w_gap · min(max(gap − gap_m_s, 0) / gap_m_s, 1); 0 for a non-finite gap."""
    if cfg.w_gap == 0.0 or not math.isfinite(gap):
        return 0.0
    return cfg.w_gap * min(max(gap - cfg.gap_m_s, 0.0) / cfg.gap_m_s, 1.0)


def _finite(value: Any) -> bool:
    arr = np.asarray(value, dtype=float)
    return bool(arr.size > 0 and np.all(np.isfinite(arr)))


def _usable(stats: Mapping[str, Any], cfg: RewardConfig) -> bool:
    time_key = "icp_time_ms" if cfg.time_source == "wall" else "compute_cost"
    keys = ("residual", time_key, "n_match", "n_down", "constrainability")
    return all(key in stats and _finite(stats[key]) for key in keys)


def icp_time_ms(stats: Mapping[str, Any], cfg: RewardConfig) -> float:
    """T, the ICP time in milliseconds that the reward charges for: ``stats['icp_time_ms']`` or
    ``stats['compute_cost'] × cfg.cost_to_ms``."""
    if cfg.time_source == "wall":
        return float(stats["icp_time_ms"])
    return float(stats["compute_cost"]) * cfg.cost_to_ms


def racing_reward(
    prev_stats: Mapping[str, Any] | None, stats: Mapping[str, Any], cfg: RewardConfig
) -> tuple[float, dict[str, float]]:
    """The reward of one step and its terms (:data:`TERM_KEYS`, all floats).

    ``prev_stats`` is the stats record of the previous step (``None`` on the first step of an
    episode, where the difference terms r_res and r_const are 0; a previous record with non-finite
    ρ or c counts as absent). A ``stats`` record missing a key or holding NaN / inf in ρ, T, the
    counts or c is an invalid step — a failed registration, not a configuration error: its reward
    is −clip with ``invalid`` = 1 and every other term 0 (the caller counts them). With
    ``cfg.w_gap > 0`` a ``stats`` record without ``wheel_v_gap`` is a configuration error
    (:class:`ConfigError` naming ``reward.w_gap``)."""
    terms = dict.fromkeys(TERM_KEYS, 0.0)
    if not _usable(stats, cfg):
        terms["reward"] = terms["total"] = -cfg.clip
        terms["invalid"] = 1.0
        return -cfg.clip, terms
    rho = float(stats["residual"])
    c = np.asarray(stats["constrainability"], dtype=float).reshape(-1)
    prev_ok = prev_stats is not None and all(
        key in prev_stats and _finite(prev_stats[key]) for key in ("residual", "constrainability")
    )
    if prev_ok:
        assert prev_stats is not None
        terms["r_res"] = float(prev_stats["residual"]) - rho  # r_res = ρ_{t−1} − ρ_t
        c_prev = np.asarray(prev_stats["constrainability"], dtype=float).reshape(-1)
        if c_prev.shape != c.shape:
            raise ConfigError(
                f"constrainability changed shape between steps: {c_prev.shape} -> {c.shape}"
            )
        terms["r_const"] = float(np.sum(c - c_prev)) / len(c)  # (1/k)·Σ (c_t − c_{t−1})
    t_ms = icp_time_ms(stats, cfg)
    terms["t_icp_ms"] = t_ms
    terms["r_icp"] = cfg.k_icp * (cfg.icp_budget_ms - max(t_ms, 0.0))
    n_down, n_match = float(stats["n_down"]), float(stats["n_match"])
    terms["r_ratio"] = n_match / n_down if n_down > 0 else 0.0
    terms["p_low"] = cfg.p_low if n_match < cfg.n_low else 0.0
    total = (
        cfg.w_res * terms["r_res"]
        + terms["r_icp"]
        + terms["r_ratio"]
        - terms["p_low"]
        + terms["r_const"]
    )
    if cfg.w_gap > 0.0:  # off (the paper's reward): the sum above, untouched
        check_gap_source(cfg.w_gap, GAP_KEY in stats, f"a pipeline that reports {GAP_KEY!r}")
        terms["p_gap"] = gap_penalty(float(stats[GAP_KEY]), cfg)
        total -= terms["p_gap"]
    terms["total"] = total
    reward = min(max(total, -cfg.clip), cfg.clip)
    terms["reward"] = reward
    return reward, terms


def calibrate_cost_to_ms(records: Iterable[Mapping[str, Any]]) -> float:
    """Milliseconds per unit of ``compute_cost``: the least-squares slope through the origin of
    ``icp_time_ms`` against ``compute_cost`` over stats records (non-finite or zero-cost records
    are ignored), for :attr:`RewardConfig.cost_to_ms` on the machine the records come from."""
    pairs = [
        (float(r["compute_cost"]), float(r["icp_time_ms"]))
        for r in records
        if "compute_cost" in r and "icp_time_ms" in r
    ]
    arr = np.array([p for p in pairs if math.isfinite(p[0]) and math.isfinite(p[1]) and p[0] > 0])
    if len(arr) == 0:
        raise ConfigError("calibrate_cost_to_ms: no record with a positive, finite compute_cost")
    cost, ms = arr[:, 0], arr[:, 1]
    return float(cost @ ms / (cost @ cost))
