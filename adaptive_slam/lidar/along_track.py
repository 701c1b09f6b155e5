"""Ground-truth-free along-track consistency checks of a front-end's estimated trajectory.

A constant-velocity front-end that nothing pins along the track follows its own prediction:
its speed is wrong after a speed change it did not see, and random-walks at constant speed in
stretches without along-track structure. Neither shows in the scan's geometry, but both show
against a second, independent sensor of the car's motion. :class:`AlongTrackCheck` keeps the
estimated positions of the last ``2 n`` scans (``n = window_scans``) and compares:

- ``imu_gap`` [m/s] — the *change* of the estimated mean speed between the last two windows
  of n scans, against the change the accelerometer integrates over the same time:

      Δv_est = L(t₁, t) / (t − t₁) − L(t₂, t₁) / (t₁ − t₂)
      Δv_imu = ∫_{t₁}^{t} a(s) (t − s) / (t − t₁) ds + ∫_{t₂}^{t₁} a(s) (s − t₂) / (t₁ − t₂) ds
      imu_gap = |Δv_est − Δv_imu|

  with t, t₁, t₂ the times of the last scan, n and 2 n scans before, L the length of the
  estimated polyline between two scans (exact on curves, unlike a chord) and a the tangential
  acceleration from the accelerometer, ``a = f_x − g · R₂₀`` (the specific force along the
  car's heading minus gravity's share along it, R₂₀ from the *estimated* orientation at the
  start of each scan interval). The IMU's samples hold over the interval that ends at them
  (zero-order hold, as ``ImuStream.propagate``); the kernel is integrated exactly over each.
  The accelerometer cannot see a constant speed error, only its change: the check measures
  how much the estimated speed moved that the car did not.
- ``wheel_gap`` [m/s] — the estimated mean speed over the last window against the wheel-speed
  sensor's mean over the same time (``sim.wheel_speed``: it sees the speed error itself, plus
  its own scale error and slip).

With ``lag_scans`` m > n the earlier window ends m scans before the last one (a longer
baseline for a slower drift; the kernel is 1 between the windows). Both are NaN until
``max(m, n) + n + 1`` (IMU) or ``n + 1`` (wheel) positions are held. Call
:meth:`AlongTrackCheck.reset` when the front-end is re-initialised.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.errors import ConfigError

FloatArray = NDArray[np.float64]


@dataclass
class AlongTrackCheck:
    """See the module docstring. ``imu_times`` (K,) / ``imu_acc_x`` (K,): the accelerometer's
    samples along the sensor's x axis (the heading); ``wheel_times`` / ``wheel_speed``: the
    wheel-speed sensor's samples; either pair may be ``None`` (its gap is then NaN)."""

    window_scans: int = 5
    imu_times: FloatArray | None = None
    imu_acc_x: FloatArray | None = None
    wheel_times: FloatArray | None = None
    wheel_speed: FloatArray | None = None
    gravity: float = 9.81
    # scans between the ends of the two windows of imu_gap (0 or ≤ window_scans: adjacent)
    lag_scans: int = 0
    _t: list[float] = field(default_factory=list, init=False, repr=False)
    _p: list[FloatArray] = field(default_factory=list, init=False, repr=False)
    _r20: list[float] = field(default_factory=list, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.window_scans < 1:
            raise ConfigError(f"window_scans must be >= 1, got {self.window_scans}")
        if self.lag_scans < 0:
            raise ConfigError(f"lag_scans must be >= 0, got {self.lag_scans}")
        self._lag = max(self.lag_scans, self.window_scans)
        for a, b, name in (
            (self.imu_times, self.imu_acc_x, "imu"),
            (self.wheel_times, self.wheel_speed, "wheel"),
        ):
            if (a is None) != (b is None) or (a is not None and b is not None and len(a) != len(b)):
                raise ConfigError(
                    f"{name}_times and its samples must be given together, same length"
                )
        if self.wheel_times is not None and self.wheel_speed is not None:
            # running sums for ZOH means in O(log K) per scan
            self._wheel_cum = np.concatenate(
                [[0.0], np.cumsum(self.wheel_speed[1:] * np.diff(self.wheel_times))]
            )

    def reset(self) -> None:
        """Forget the held positions (the front-end was re-initialised)."""
        self._t.clear()
        self._p.clear()
        self._r20.clear()

    def update(self, time_s: float, pose: FloatArray) -> None:
        """Hold the estimated pose (4×4, sensor → world) of the scan at ``time_s``."""
        if self._t and time_s <= self._t[-1]:
            raise ConfigError(f"scan times must increase: {time_s} after {self._t[-1]}")
        self._t.append(float(time_s))
        self._p.append(np.asarray(pose[:3, 3], dtype=np.float64).copy())
        self._r20.append(float(pose[2, 0]))
        keep = self._lag + self.window_scans + 1
        if len(self._t) > keep:
            del self._t[0], self._p[0], self._r20[0]

    def _length(self, lo: int, hi: int) -> float:
        """Polyline length of the held positions ``lo`` … ``hi`` (indices into the history)."""
        pts = np.asarray(self._p[lo : hi + 1])
        return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())

    def _times(self) -> tuple[int, float, float, float, float] | None:
        """Index of the last scan in the history and the windows' times t, t₁ (start of the
        last window), t₃ (end of the earlier one) and t₂ (its start); None if too short."""
        n, m = self.window_scans, self._lag
        if len(self._t) < m + n + 1:
            return None
        k = len(self._t) - 1
        return k, self._t[k], self._t[k - n], self._t[k - m], self._t[k - m - n]

    def estimated_speed_change(self) -> float:
        """Δv_est [m/s] (NaN without enough positions)."""
        w = self._times()
        if w is None:
            return float("nan")
        k, t, t1, t3, t2 = w
        n, m = self.window_scans, self._lag
        return self._length(k - n, k) / (t - t1) - self._length(k - m - n, k - m) / (t3 - t2)

    def imu_speed_change(self) -> float:
        """Δv_imu [m/s]: the accelerometer's tangential acceleration integrated with the
        kernel K(s) = (s − t₂)/(t₃ − t₂) over the earlier window, 1 between the windows and
        (t − s)/(t − t₁) over the last one (NaN without the IMU or enough positions)."""
        w = self._times()
        if self.imu_times is None or self.imu_acc_x is None or w is None:
            return float("nan")
        k, t, t1, t3, t2 = w
        first = k - self._lag - self.window_scans
        times = self.imu_times
        if t2 < times[0] or t > times[-1]:
            return float("nan")
        cuts = np.asarray(self._t[first:])
        inner = times[
            int(np.searchsorted(times, t2, side="right")) : int(
                np.searchsorted(times, t, side="left")
            )
        ]
        # pieces that each lie in one IMU sample's hold interval and one scan interval
        edges = np.unique(np.concatenate([[t2, t], inner, cuts]))
        a_lo, a_hi = edges[:-1], edges[1:]
        mid = 0.5 * (a_lo + a_hi)
        sample = np.minimum(np.searchsorted(times, mid, side="left"), len(times) - 1)
        scan = np.searchsorted(cuts, mid, side="right") - 1  # the scan interval's start
        r20 = np.asarray(self._r20[first:])[scan]
        a_tan = self.imu_acc_x[sample] - self.gravity * r20
        # exact integral of the piecewise-linear kernel over each piece
        w_b, w_a = t3 - t2, t - t1
        weight = np.where(
            mid < t3,
            ((a_hi - t2) ** 2 - (a_lo - t2) ** 2) / (2.0 * w_b),
            np.where(
                mid < t1,
                a_hi - a_lo,
                ((t - a_lo) ** 2 - (t - a_hi) ** 2) / (2.0 * w_a),
            ),
        )
        return float(np.sum(weight * a_tan))

    def imu_gap(self) -> float:
        """|Δv_est − Δv_imu| [m/s] over the last two windows (NaN when not available)."""
        return abs(self.estimated_speed_change() - self.imu_speed_change())

    def wheel_gap(self) -> float:
        """|estimated mean speed − wheel-speed mean| [m/s] over the last window."""
        n = self.window_scans
        if self.wheel_times is None or len(self._t) < n + 1:
            return float("nan")
        k = len(self._t) - 1
        t, t1 = self._t[k], self._t[k - n]
        v_est = self._length(k - n, k) / (t - t1)
        return abs(v_est - self._wheel_mean(t1, t))

    def _wheel_mean(self, t0: float, t1: float) -> float:
        """Mean of the wheel speed over (t0, t1], each sample held over the interval ending at
        it (NaN outside the samples)."""
        assert self.wheel_times is not None
        times = self.wheel_times
        if t0 < times[0] or t1 > times[-1]:
            return float("nan")

        def integral(t: float) -> float:  # ∫_{times[0]}^{t} v
            j = int(np.searchsorted(times, t, side="left"))
            if j == 0:
                return 0.0
            assert self.wheel_speed is not None
            return float(self._wheel_cum[j - 1] + self.wheel_speed[j] * (t - times[j - 1]))

        return (integral(t1) - integral(t0)) / (t1 - t0)
