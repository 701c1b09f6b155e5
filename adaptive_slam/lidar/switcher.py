"""A rule-based adaptive front-end: a light configuration, switched to a heavy one while a
ground-truth-free signal says the scene or the motion is risky.

The baseline a learned controller must beat (issue "the racing paper's result", part C): each
scan, before it is localized, the rule reads one signal and runs the heavy parameters while the
signal is past its threshold, and for ``hold_scans`` scans after it last was (hysteresis, so
the front-end does not flap between two submaps). Signals, none of which reads ground truth:

- ``paper_min_ct``: the smallest translation component of the racing paper's constrainability
  score c of the previous scan (low = degenerate);
- ``planar_cx``: the along-heading component of the score formed with every matched point whose
  map neighbourhood is planar as a point-to-plane pair (``all_planar_diagonal``, eq. 3's
  normalisation), of the previous scan (low = degenerate);
- ``planar_info_y``: the lateral information (Schur complement) of the same all-planar pairs
  of the previous scan (low = nothing pins the car across the track: an open stretch);
- ``paper_cy``: the lateral component of the paper's c of the previous scan (low = degenerate);
- ``imu_accel``: the magnitude of the accelerometer's longitudinal specific force averaged over
  the last scan period (high = the constant-velocity prediction is wrong);
- ``imu_dv_gap``: the along-track check of ``lidar.along_track`` up to the previous scan —
  how far the change of the front-end's estimated speed over the last two windows of
  ``along_window_scans`` scans disagrees with the change the accelerometer integrates (m/s;
  high = the estimate drifts along the track: a missed speed change, or the constant-velocity
  estimate's random walk at constant speed);
- ``wheel_v_gap``: the estimated mean speed over the last window against a wheel-speed
  sensor's (``sim.wheel_speed``; needs ``wheel_times`` / ``wheel_speed``; high = drift);
- ``none``: never switch (the light configuration as a static baseline).

With ``rate_limited`` the parameters move toward the chosen set by at most one step of their
:data:`~adaptive_slam.lidar.localizer.PARAM_SPACE` entry per scan — the racing paper's bounded
incremental action space, which a learned controller acting through the env also has.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.errors import ConfigError
from adaptive_slam.lidar.along_track import AlongTrackCheck
from adaptive_slam.lidar.localizer import PARAM_SPACE, AdaptiveLocalizer

FloatArray = NDArray[np.float64]

SIGNALS = (
    "none",
    "paper_min_ct",
    "paper_cy",
    "planar_cx",
    "planar_info_y",
    "imu_accel",
    "imu_dv_gap",
    "wheel_v_gap",
)
#: signals read from the front-end's estimated track (the high-is-risky ones with imu_accel)
TRACK_SIGNALS = ("imu_dv_gap", "wheel_v_gap")


@dataclass
class RuleSwitcher:
    """``run_laps`` controller: ``light`` / ``heavy`` parameter sets, the ``signal`` (one of
    :data:`SIGNALS`), its ``threshold`` and ``hold_scans``. ``imu_times`` (K,) and
    ``imu_acc_x`` (K,) are the accelerometer's samples (needed for ``imu_accel``);
    ``scan_times`` (N,) the drive's scan times, indexed by the sample index ``run_laps``
    passes. Counts the scans run heavy in :attr:`n_heavy`."""

    light: dict[str, float]
    heavy: dict[str, float]
    signal: str = "none"
    threshold: float = 0.0
    hold_scans: int = 10
    scan_times: FloatArray | None = None
    imu_times: FloatArray | None = None
    imu_acc_x: FloatArray | None = None
    period_s: float = 0.1
    rate_limited: bool = False
    # further (signal, threshold) pairs: the scan is risky when any of the rules says so
    also: tuple[tuple[str, float], ...] = ()
    # the along-track signals: their window (scans) and the wheel-speed sensor's samples
    along_window_scans: int = 5
    wheel_times: FloatArray | None = None
    wheel_speed: FloatArray | None = None

    def __post_init__(self) -> None:
        names = (self.signal, *(a for a, _ in self.also))
        for name in names:
            if name not in SIGNALS:
                raise ConfigError(f"signal must be one of {', '.join(SIGNALS)}, got {name!r}")
        if "imu_dv_gap" in names and (
            self.imu_times is None or self.imu_acc_x is None or self.scan_times is None
        ):
            raise ConfigError("signal imu_dv_gap needs imu_times, imu_acc_x and scan_times")
        if "wheel_v_gap" in names and (
            self.wheel_times is None or self.wheel_speed is None or self.scan_times is None
        ):
            raise ConfigError("signal wheel_v_gap needs wheel_times, wheel_speed and scan_times")
        self._track = (
            AlongTrackCheck(
                self.along_window_scans,
                self.imu_times,
                self.imu_acc_x,
                self.wheel_times,
                self.wheel_speed,
            )
            if any(n in TRACK_SIGNALS for n in names)
            else None
        )
        self._loc: AdaptiveLocalizer | None = None
        self._prev_index: int | None = None
        if self.hold_scans < 0:
            raise ConfigError(f"hold_scans must be >= 0, got {self.hold_scans}")
        if "imu_accel" in (self.signal, *(a for a, _ in self.also)) and (
            self.imu_times is None or self.imu_acc_x is None or self.scan_times is None
        ):
            raise ConfigError("signal imu_accel needs imu_times, imu_acc_x and scan_times")
        self._since_risky = self.hold_scans + 1
        self._heavy_now = False
        self.n_heavy = 0
        self.n_scans = 0
        if self.imu_times is not None and self.imu_acc_x is not None:
            # running sum for window means in O(1) per scan
            self._cum = np.concatenate([[0.0], np.cumsum(self.imu_acc_x)])

    def value(
        self, last_stats: dict[str, Any] | None, index: int, signal: str | None = None
    ) -> float:
        """The signal (default :attr:`signal`) before scan ``index`` (NaN when it is not
        available yet)."""
        signal = self.signal if signal is None else signal
        if signal == "imu_accel":
            assert self.scan_times is not None and self.imu_times is not None
            t = float(self.scan_times[index])
            lo = int(np.searchsorted(self.imu_times, t - self.period_s, side="left"))
            hi = int(np.searchsorted(self.imu_times, t, side="right"))
            if hi <= lo:
                return float("nan")
            return abs(float(self._cum[hi] - self._cum[lo]) / (hi - lo))
        if signal == "imu_dv_gap":
            return self._track.imu_gap() if self._track is not None else float("nan")
        if signal == "wheel_v_gap":
            return self._track.wheel_gap() if self._track is not None else float("nan")
        if last_stats is None:
            return float("nan")
        if signal == "paper_min_ct":
            return float(np.min(np.asarray(last_stats["constrainability"])[3:]))
        if signal == "paper_cy":
            return float(np.asarray(last_stats["constrainability"])[4])
        if signal == "planar_info_y":
            return float(np.asarray(last_stats.get("all_planar_information", np.zeros(3)))[1])
        if signal == "planar_cx":
            d = np.asarray(last_stats.get("all_planar_diagonal", np.zeros(6)))[3:]
            top = float(d.max())
            return float(d[0] / top) if top > 0 else 0.0
        return float("nan")

    def risky(
        self, value: float, signal: str | None = None, threshold: float | None = None
    ) -> bool:
        """Whether ``value`` of ``signal`` (default :attr:`signal`) is past ``threshold``."""
        signal = self.signal if signal is None else signal
        threshold = self.threshold if threshold is None else threshold
        if not np.isfinite(value) or signal == "none":
            return False
        if signal == "imu_accel" or signal in TRACK_SIGNALS:
            return value > threshold
        return value < threshold

    def any_risky(self, last_stats: dict[str, Any] | None, index: int) -> bool:
        """Whether any of the rules (``signal`` and ``also``) flags scan ``index``."""
        for name, thr in ((self.signal, self.threshold), *self.also):
            if self.risky(self.value(last_stats, index, name), name, thr):
                return True
        return False

    def observe(self, loc: AdaptiveLocalizer, index: int) -> None:
        """Hold the estimate of the scan stepped since the last call (the along-track
        signals' input); a new localizer (re-initialised after a failed lap) starts afresh."""
        if self._track is None:
            return
        if loc is not self._loc:
            self._track.reset()
            self._loc = loc
        elif self._prev_index is not None:
            assert self.scan_times is not None
            self._track.update(float(self.scan_times[self._prev_index]), loc.pose)
        self._prev_index = index

    def __call__(
        self, loc: AdaptiveLocalizer, last_stats: dict[str, Any] | None, index: int
    ) -> None:
        self.observe(loc, index)
        risky = self.any_risky(last_stats, index)
        self._since_risky = 0 if risky else self._since_risky + 1
        heavy = self._since_risky <= self.hold_scans
        target = self.heavy if heavy else self.light
        if self.rate_limited:
            if self.n_scans == 0:
                loc.set_params(**self.light)
            else:
                current = loc.params
                moves = {}
                for spec in PARAM_SPACE:
                    if spec.name in target:
                        delta = float(target[spec.name]) - float(current[spec.name])
                        moves[spec.name] = current[spec.name] + float(
                            np.clip(delta, -spec.step, spec.step)
                        )
                loc.set_params(**moves)
        elif heavy != self._heavy_now or self.n_scans == 0:
            loc.set_params(**target)
        self._heavy_now = heavy
        self.n_scans += 1
        self.n_heavy += int(heavy)
