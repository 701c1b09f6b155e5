"""A race car driven around a closed track: speed profile, continuous-time motion and sensor poses.

The racing paper's vehicle is an IndyCar on an oval at 45–120 mph (20–54 m/s). ``speed_profile``
turns a closed path into the fastest speed the car can hold under a lateral-acceleration (grip)
limit and separate acceleration / braking limits; ``simulate_drive`` drives that profile for some
laps (each lap's profile scaled by a random factor, optionally after a standstill and a launch from
rest) and returns a ``Drive``: sensor poses at the LiDAR rate plus closed-form, differentiable
functions of time (pose, velocity, acceleration, angular velocity) for motion-distorted sweeps and
for the IMU simulator.

Model. The path is a periodic cubic spline of the (optionally smoothed) track line parameterised
by arc length ``s`` (``LoopPath``). The speed profile lives on a uniform ``s`` grid (about 0.5 m)
with ``v²`` linear in ``s`` between grid nodes, i.e. constant acceleration on every piece, so
``s(t)`` is a piecewise quadratic known in closed form and the position ``p(s(t))`` has exact
derivatives ``ṗ = p'(s) ṡ`` and ``p̈ = p''(s) ṡ² + p'(s) s̈`` (tangential plus ``v² κ`` normal
acceleration). The heading follows the path tangent, so the yaw rate is ``v κ``. An optional height
field ``z = height_fn(x, y)`` lifts the car (the sensor sits ``sensor_height_m`` above it) and tilts
it onto the surface (pitch from the slope along the path, roll from the slope across it); the
vertical velocity uses the chain rule with a finite-difference gradient and the vertical
acceleration and the angular velocity of a tilted car are central differences in time — adequate
for the smooth, small slopes of a race track.

Frames: the world frame is the track's (x, y in metres, z up); the sensor frame has x forward
along the path tangent, y to the left, z up. Poses map sensor points into the world (``se3``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from adaptive_slam.config_build import FINITE, NON_NEGATIVE, POSITIVE, at_least, domains, in_range
from adaptive_slam.errors import ConfigError
from adaptive_slam.geometry import se3
from adaptive_slam.geometry.trajectory3d import Trajectory3D

FloatArray = NDArray[np.float64]
HeightFn = Callable[[FloatArray], FloatArray]

#: Grid spacing of the speed profile along the path (metres).
PROFILE_STEP_M = 0.5
#: Finite-difference step of the height-field gradient (metres) and of time derivatives (seconds).
_GRAD_STEP_M = 0.1
_TIME_STEP_S = 1e-3

LINES = ("centre", "raceline")


# --------------------------------------------------------------------------------------------------
# The path
# --------------------------------------------------------------------------------------------------


class LoopPath:
    """A closed planar path (periodic cubic spline) parameterised by arc length ``s`` in metres.

    ``xy`` (N, 2) are the loop's points in metres, in driving order; a last point repeating the
    first is dropped and consecutive duplicates are ignored. With ``smoothing_m`` > 0 the points
    are first resampled uniformly along the path and smoothed by a periodic Gaussian of that
    standard deviation (metres of path), which removes the curvature noise of surveyed centre lines
    (a 5 m Gaussian shrinks a 100 m radius circle by 0.1 %). The spline is fitted twice, the
    second time over the arc length of the first, so its parameter equals arc length to better
    than 1e-5 relative. ``point_s`` (N,) is the arc length of each kept input point.
    """

    def __init__(self, xy: ArrayLike, smoothing_m: float = 0.0) -> None:
        pts = np.asarray(xy, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(f"path points must have shape (N, 2), got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("path points contain NaN or infinite values")
        if smoothing_m < 0:
            raise ValueError(f"smoothing_m must be >= 0, got {smoothing_m}")
        scale = max(float(np.ptp(pts, axis=0).max()), 1e-9) if len(pts) else 1.0
        if len(pts) > 1 and np.linalg.norm(pts[-1] - pts[0]) < 1e-9 * scale:
            pts = pts[:-1]
        # zero-length steps would give a non-increasing spline parameter
        keep = np.ones(len(pts), dtype=bool)
        if len(pts) > 1:
            keep[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9 * scale
        self._input_index = np.flatnonzero(keep)
        pts = pts[keep]
        if len(pts) < 4:
            raise ValueError(f"a closed path needs at least 4 distinct points, got {len(pts)}")

        spline, u = _periodic_spline(pts)
        u_dense, s_dense = _arc_length(spline, u[-1], 32 * len(pts))
        length = float(s_dense[-1])
        n_nodes = int(max(2 * len(pts), np.ceil(length / 1.0)))
        s_nodes = np.arange(n_nodes) * (length / n_nodes)
        nodes = spline(np.interp(s_nodes, s_dense, u_dense))
        if smoothing_m > 0:
            sigma = smoothing_m / (length / n_nodes)
            nodes = gaussian_filter1d(nodes, sigma, axis=0, mode="wrap")
        # second fit: the parameter of the resampled nodes is (close to) arc length already; one
        # more arc-length pass makes it exact to the spline's own accuracy
        spline2, u2 = _periodic_spline(nodes)
        u2_dense, s2_dense = _arc_length(spline2, u2[-1], 16 * n_nodes)
        self.length_m = float(s2_dense[-1])
        s_final = np.interp(u2[:-1], u2_dense, s2_dense)
        self._spline, _ = _periodic_spline(nodes, s_final, self.length_m)
        # the input points' positions along the final path: their fraction of the first fit's arc
        # length (smoothing shrinks the path uniformly to first order)
        self.point_s = np.interp(u[:-1], u_dense, s_dense) * (self.length_m / length)

    @property
    def input_index(self) -> NDArray[np.int64]:
        """Indices (N,) of the input points kept (a closing repeat and duplicates are dropped)."""
        return self._input_index

    def position(self, s: ArrayLike) -> FloatArray:
        """Points (…, 2) at arc lengths ``s`` (…,), metres; ``s`` wraps around the loop."""
        return np.asarray(self._spline(np.asarray(s, dtype=np.float64)), dtype=np.float64)

    def derivative(self, s: ArrayLike, order: int = 1) -> FloatArray:
        """``d^order p / ds^order`` (…, 2) at ``s`` (order 1: unit tangent up to 1e-5)."""
        return np.asarray(self._spline(np.asarray(s, dtype=np.float64), order), dtype=np.float64)

    def heading(self, s: ArrayLike) -> FloatArray:
        """Tangent direction (…,) in radians at ``s``."""
        d1 = self.derivative(s, 1)
        return np.arctan2(d1[..., 1], d1[..., 0])

    def curvature(self, s: ArrayLike) -> FloatArray:
        """Signed curvature (…,) in 1/m at ``s`` (positive turning left)."""
        d1, d2 = self.derivative(s, 1), self.derivative(s, 2)
        cross = d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]
        return np.asarray(cross / np.linalg.norm(d1, axis=-1) ** 3, dtype=np.float64)


def _periodic_spline(
    pts: FloatArray, u: FloatArray | None = None, period: float | None = None
) -> tuple[CubicSpline, FloatArray]:
    """Periodic cubic spline through ``pts`` (N, 2) at parameters ``u`` (N,) (default chord length)
    with the loop closing at ``period``; returns the spline and the closed parameter list (N+1,)."""
    closed = np.vstack([pts, pts[:1]])
    if u is None:
        u_closed = np.concatenate(
            [[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))]
        )
    else:
        u_closed = np.concatenate([u, [period if period is not None else u[-1]]])
    return CubicSpline(u_closed, closed, bc_type="periodic", axis=0), u_closed


def _arc_length(spline: CubicSpline, period: float, n: int) -> tuple[FloatArray, FloatArray]:
    """Dense parameters (n+1,) over one period and the arc length (n+1,) at each (Simpson)."""
    u = np.linspace(0.0, period, 2 * n + 1)
    speed = np.linalg.norm(spline(u, 1), axis=1)
    h = u[1] - u[0]
    # Simpson on pairs of sub-intervals: integrate from node 2k to 2k+2
    pieces = (speed[:-2:2] + 4.0 * speed[1:-1:2] + speed[2::2]) * (h / 3.0)
    s = np.concatenate([[0.0], np.cumsum(pieces)])
    return u[::2], s


# --------------------------------------------------------------------------------------------------
# Speed profile
# --------------------------------------------------------------------------------------------------


def _check_limits(
    v_max_mps: float, a_lat_mps2: float, a_accel_mps2: float, a_brake_mps2: float, v_min_mps: float
) -> None:
    for key, value in (
        ("v_max_mps", v_max_mps),
        ("a_lat_mps2", a_lat_mps2),
        ("a_accel_mps2", a_accel_mps2),
        ("a_brake_mps2", a_brake_mps2),
    ):
        if not (np.isfinite(value) and value > 0):
            raise ConfigError(f"{key} must be a positive number, got {value!r}")
    if not (np.isfinite(v_min_mps) and 0 <= v_min_mps <= v_max_mps):
        raise ConfigError(f"v_min_mps must lie in [0, v_max_mps={v_max_mps}], got {v_min_mps!r}")


def _forward_pass(v_lim: FloatArray, s: FloatArray, a: float) -> FloatArray:
    """Largest speeds ≤ ``v_lim`` with ``v_{i+1}² ≤ v_i² + 2 a (s_{i+1} − s_i)`` (no wrap).

    Chaining the constraint gives ``v_i² = min_{j ≤ i} (v_lim_j² + 2 a (s_i − s_j))``, a running
    minimum — the exact result of the sequential pass, vectorised.
    """
    w = v_lim**2 - 2.0 * a * s
    return np.sqrt(np.maximum(2.0 * a * s + np.minimum.accumulate(w), 0.0))


def _backward_pass(v_lim: FloatArray, s: FloatArray, a: float) -> FloatArray:
    """Largest speeds ≤ ``v_lim`` that can brake at ``a`` into every later limit (no wrap)."""
    return _forward_pass(v_lim[::-1], s[-1] - s[::-1], a)[::-1]


def _periodic_profile(v_lim: FloatArray, step: float, a_accel: float, a_brake: float) -> FloatArray:
    """Speed profile on a uniform periodic grid (n,) of spacing ``step`` from the limits ``v_lim``.

    Starting both passes at the slowest limit makes one forward and one backward lap the fixed
    point of the iterated periodic passes: nothing can lower the global minimum, so the loop's
    wrap-around never feeds back a tighter value (checked by the final loop, which at most repeats
    once for round-off).
    """
    n = len(v_lim)
    start = int(np.argmin(v_lim))
    rolled = np.roll(v_lim, -start)
    v = np.concatenate([rolled, rolled[:1]])
    s = np.arange(n + 1, dtype=np.float64) * step
    for _ in range(4):
        new = _backward_pass(_forward_pass(v, s, a_accel), s, a_brake)
        new[-1] = new[0] = min(new[0], new[-1])
        if np.allclose(new, v, rtol=0.0, atol=1e-12):
            break
        v = new
    return np.roll(new[:-1], start)


def _limit_speed(
    kappa: FloatArray, v_max_mps: float, a_lat_mps2: float, v_min_mps: float
) -> FloatArray:
    """Grip-limited speed ``min(v_max, sqrt(a_lat / |κ|))`` floored at ``v_min``."""
    with np.errstate(divide="ignore"):
        v_grip = np.sqrt(a_lat_mps2 / np.abs(kappa))
    return np.clip(np.minimum(v_grip, v_max_mps), v_min_mps, v_max_mps)


def speed_profile(
    xy: ArrayLike,
    v_max_mps: float,
    a_lat_mps2: float,
    a_accel_mps2: float,
    a_brake_mps2: float,
    v_min_mps: float = 0.0,
    *,
    smoothing_m: float = 5.0,
) -> FloatArray:
    """Fastest steady-lap speed (N,) in m/s at each point of the closed path ``xy`` (N, 2), metres.

    The curvature ``κ`` of the (``smoothing_m``-smoothed, see ``LoopPath``) periodic spline gives
    the grip limit ``v_lim = min(v_max, sqrt(a_lat / |κ|))``, floored at ``v_min`` (the speed
    limit profile's floor); a forward pass then caps acceleration (``v_{i+1}² ≤ v_i² + 2 a_accel
    ds``) and a backward pass braking (``a_brake``), periodically around the loop, on a grid of
    about ``PROFILE_STEP_M``; the result is read at the input points. Accelerations in m/s².
    """
    _check_limits(v_max_mps, a_lat_mps2, a_accel_mps2, a_brake_mps2, v_min_mps)
    pts = np.asarray(xy, dtype=np.float64)
    path = LoopPath(pts, smoothing_m=smoothing_m)
    grid, step = _grid(path.length_m)
    v_lim = _limit_speed(path.curvature(grid), v_max_mps, a_lat_mps2, v_min_mps)
    v_grid = _periodic_profile(v_lim, step, a_accel_mps2, a_brake_mps2)
    # v² is linear between grid nodes (constant acceleration), so interpolate v²
    v_sq = np.interp(path.point_s, grid, v_grid**2, period=path.length_m)
    out = np.full(len(pts), np.nan)
    out[path.input_index] = np.sqrt(v_sq)
    # dropped duplicates take the speed of the point they repeat
    return _fill_forward(out)


def _fill_forward(v: FloatArray) -> FloatArray:
    idx = np.where(np.isfinite(v), np.arange(len(v)), 0)
    np.maximum.accumulate(idx, out=idx)
    return np.asarray(v[idx], dtype=np.float64)


def _grid(length_m: float) -> tuple[FloatArray, float]:
    n = max(int(np.ceil(length_m / PROFILE_STEP_M)), 8)
    step = length_m / n
    return np.arange(n, dtype=np.float64) * step, step


# --------------------------------------------------------------------------------------------------
# Drive configuration and result
# --------------------------------------------------------------------------------------------------


@domains(
    v_max_mps=POSITIVE,
    v_min_mps=NON_NEGATIVE,
    a_lat_mps2=POSITIVE,
    a_accel_mps2=POSITIVE,
    a_brake_mps2=POSITIVE,
    speed_scale_jitter=in_range(0.0, 1.0, high_open=True),
    sensor_height_m=FINITE,
    rate_hz=POSITIVE,
    laps=at_least(1),
    start_standstill_s=NON_NEGATIVE,
    smoothing_m=NON_NEGATIVE,
    speed_changes_per_lap=NON_NEGATIVE,
)
@dataclass
class DriveConfig:
    """How the simulated race car drives (SI units: m, s, m/s, m/s²).

    ``line``: which track line the caller passes to ``simulate_drive`` (``'centre'`` or
    ``'raceline'``; see ``select_line``). ``v_max_mps`` 54 ≈ 120 mph and ``v_min_mps`` 20 ≈ 45 mph
    bound the speed-limit profile; ``a_lat_mps2`` 20 (≈ 2 g, IndyCar high downforce),
    ``a_accel_mps2`` 8 and ``a_brake_mps2`` 15 are the grip / traction / braking limits.
    ``speed_scale_jitter`` j: each lap's profile is scaled by a factor drawn uniformly in
    [1 − j, 1 + j] (clipped to [v_min, v_max]; the longitudinal limits stay hard). ``laps`` laps are
    driven; ``sensor_height_m`` puts the sensor above the road; poses are sampled at ``rate_hz``.
    ``start_standstill_s``: the car first stands still this long (poses constant), then launches
    from rest at ``a_accel_mps2``; ``launch`` also starts from rest without standstill, otherwise
    the car starts at the lap's speed (flying start). ``smoothing_m``: see ``LoopPath``.
    ``speed_changes_per_lap`` k: a test programme of k target speeds per lap, each drawn uniformly
    in [v_min, v_max] from a random point of the lap on, capping the grip-limited profile — so the
    car also brakes and accelerates on straights (0: the grip limit alone).
    """

    line: str = "centre"
    v_max_mps: float = 54.0
    v_min_mps: float = 20.0
    a_lat_mps2: float = 20.0
    a_accel_mps2: float = 8.0
    a_brake_mps2: float = 15.0
    speed_scale_jitter: float = 0.1
    sensor_height_m: float = 0.9
    rate_hz: float = 10.0
    laps: int = 1
    start_standstill_s: float = 0.0
    launch: bool = False
    smoothing_m: float = 5.0
    speed_changes_per_lap: int = 0

    def validate(self) -> None:
        """Raise ``ConfigError`` naming the first invalid key and its value."""
        if self.line not in LINES:
            raise ConfigError(f"line must be one of {LINES}, got {self.line!r}")
        _check_limits(
            self.v_max_mps, self.a_lat_mps2, self.a_accel_mps2, self.a_brake_mps2, self.v_min_mps
        )
        if not (0 <= self.speed_scale_jitter < 1):
            raise ConfigError(
                f"speed_scale_jitter must lie in [0, 1), got {self.speed_scale_jitter!r}"
            )
        if not (np.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ConfigError(f"rate_hz must be a positive number, got {self.rate_hz!r}")
        if int(self.laps) != self.laps or self.laps < 1:
            raise ConfigError(f"laps must be a positive integer, got {self.laps!r}")
        if not (np.isfinite(self.start_standstill_s) and self.start_standstill_s >= 0):
            raise ConfigError(f"start_standstill_s must be >= 0, got {self.start_standstill_s!r}")
        if not (np.isfinite(self.sensor_height_m)):
            raise ConfigError(f"sensor_height_m must be finite, got {self.sensor_height_m!r}")
        if not (np.isfinite(self.smoothing_m) and self.smoothing_m >= 0):
            raise ConfigError(f"smoothing_m must be >= 0, got {self.smoothing_m!r}")

    @property
    def starts_from_rest(self) -> bool:
        """Whether the drive begins at zero speed (standstill or ``launch``)."""
        return self.launch or self.start_standstill_s > 0


def select_line(centre_xy: ArrayLike, raceline_xy: ArrayLike | None, line: str) -> FloatArray:
    """The (N, 2) path to drive for ``line`` (``'centre'`` or ``'raceline'``), from plain arrays.

    Raises ``ConfigError`` for an unknown line or a raceline requested where there is none.
    """
    if line == "centre":
        return np.asarray(centre_xy, dtype=np.float64)
    if line == "raceline":
        if raceline_xy is None:
            raise ConfigError("line='raceline' but this track has no racing line")
        return np.asarray(raceline_xy, dtype=np.float64)
    raise ConfigError(f"line must be one of {LINES}, got {line!r}")


class _Motion:
    """Closed-form ``s(t)`` over the unrolled multi-lap speed grid, plus the path and height field.

    Grid nodes ``s_g`` (G,) with speeds ``v_g`` (G,) and node times ``t_g`` (G,); between nodes the
    acceleration ``a_g`` (G−1,) is constant. Before ``t_g[0]`` the car stands at ``s = 0`` (start
    from rest) or extrapolates at its start speed; after ``t_g[-1]`` it keeps its final speed.
    """

    def __init__(
        self,
        path: LoopPath,
        s_g: FloatArray,
        v_g: FloatArray,
        t0: float,
        height_fn: HeightFn | None,
        sensor_height_m: float,
        from_rest: bool,
    ) -> None:
        self.path = path
        self.s_g = s_g
        self.v_g = v_g
        ds = np.diff(s_g)
        self.a_g = (v_g[1:] ** 2 - v_g[:-1] ** 2) / (2.0 * ds)
        # exact time of a constant-acceleration piece; fine at v = 0 (launch)
        self.t_g = t0 + np.concatenate([[0.0], np.cumsum(2.0 * ds / (v_g[:-1] + v_g[1:]))])
        self.height_fn = height_fn
        self.sensor_height_m = sensor_height_m
        self.from_rest = from_rest

    @property
    def t_end(self) -> float:
        return float(self.t_g[-1])

    def s_state(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``s``, ``ṡ``, ``s̈`` (K,) at times ``t`` (K,)."""
        k = np.clip(np.searchsorted(self.t_g, t, side="right") - 1, 0, len(self.a_g) - 1)
        tau = t - self.t_g[k]
        a = self.a_g[k]
        s = self.s_g[k] + self.v_g[k] * tau + 0.5 * a * tau**2
        sd = self.v_g[k] + a * tau
        sdd = a.copy()
        before = t < self.t_g[0]
        if np.any(before):
            dt = t[before] - self.t_g[0]
            v0 = 0.0 if self.from_rest else self.v_g[0]
            s[before] = self.s_g[0] + v0 * dt
            sd[before] = v0
            sdd[before] = 0.0
        after = t > self.t_g[-1]
        if np.any(after):
            s[after] = self.s_g[-1] + self.v_g[-1] * (t[after] - self.t_g[-1])
            sd[after] = self.v_g[-1]
            sdd[after] = 0.0
        return s, sd, sdd

    def _planar(self, t: FloatArray) -> tuple[FloatArray, ...]:
        s, sd, sdd = self.s_state(t)
        p = self.path.position(s)
        d1 = self.path.derivative(s, 1)
        d2 = self.path.derivative(s, 2)
        return s, sd, sdd, p, d1, d2

    def _height(self, p: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Road height (K,) and its gradient (K, 2) at planar points ``p`` (K, 2)."""
        assert self.height_fn is not None
        e = _GRAD_STEP_M
        ex, ey = np.array([e, 0.0]), np.array([0.0, e])
        h = np.asarray(self.height_fn(p), dtype=np.float64).reshape(-1)
        stacked = np.concatenate([p + ex, p - ex, p + ey, p - ey])
        hh = np.asarray(self.height_fn(stacked), dtype=np.float64).reshape(4, -1)
        grad = np.stack([(hh[0] - hh[1]) / (2 * e), (hh[2] - hh[3]) / (2 * e)], axis=-1)
        return h, grad

    def rotation(self, d1: FloatArray, grad: FloatArray | None) -> FloatArray:
        """Sensor rotations (K, 3, 3): x along the tangent on the surface, z the surface normal."""
        tangent = d1 / np.linalg.norm(d1, axis=-1, keepdims=True)
        n = len(tangent)
        if grad is None:
            c, s = tangent[:, 0], tangent[:, 1]
            rot = np.zeros((n, 3, 3))
            rot[:, 0, 0], rot[:, 0, 1] = c, -s
            rot[:, 1, 0], rot[:, 1, 1] = s, c
            rot[:, 2, 2] = 1.0
            return rot
        x = np.column_stack([tangent, np.einsum("ij,ij->i", tangent, grad)])
        x /= np.linalg.norm(x, axis=1, keepdims=True)
        normal = np.column_stack([-grad, np.ones(n)])
        y = np.cross(normal, x)
        y /= np.linalg.norm(y, axis=1, keepdims=True)
        z = np.cross(x, y)
        return np.stack([x, y, z], axis=-1)

    def poses(self, t: FloatArray) -> FloatArray:
        _, _, _, p, d1, _ = self._planar(t)
        if self.height_fn is None:
            z = np.full(len(t), self.sensor_height_m)
            rot = self.rotation(d1, None)
        else:
            h, grad = self._height(p)
            z = h + self.sensor_height_m
            rot = self.rotation(d1, grad)
        return se3.make_pose(rot, np.column_stack([p, z]))

    def velocity(self, t: FloatArray) -> FloatArray:
        _, sd, _, p, d1, _ = self._planar(t)
        v_xy = d1 * sd[:, None]
        if self.height_fn is None:
            vz = np.zeros(len(t))
        else:
            _, grad = self._height(p)
            vz = np.einsum("ij,ij->i", grad, v_xy)
        return np.column_stack([v_xy, vz])

    def acceleration(self, t: FloatArray) -> FloatArray:
        _, sd, sdd, _, d1, d2 = self._planar(t)
        a_xy = d2 * (sd**2)[:, None] + d1 * sdd[:, None]
        if self.height_fn is None:
            az = np.zeros(len(t))
        else:
            dt = _TIME_STEP_S
            az = (self.velocity(t + dt)[:, 2] - self.velocity(t - dt)[:, 2]) / (2 * dt)
        return np.column_stack([a_xy, az])

    def angular_velocity(self, t: FloatArray) -> FloatArray:
        _, sd, _, _, d1, d2 = self._planar(t)
        if self.height_fn is None:
            cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
            yaw_rate = cross / np.einsum("ij,ij->i", d1, d1) * sd
            return np.column_stack([np.zeros((len(t), 2)), yaw_rate])
        dt = _TIME_STEP_S
        r_plus = self.poses(t + dt)[:, :3, :3]
        r_minus = self.poses(t - dt)[:, :3, :3]
        # R(t+δ) = Exp(ω δ·2) R(t−δ) with ω in the world frame
        rel = r_plus @ np.swapaxes(r_minus, 1, 2)
        return np.asarray(Rotation.from_matrix(rel).as_rotvec() / (2 * dt), dtype=np.float64)


def _as_times(t: ArrayLike) -> tuple[FloatArray, bool]:
    arr = np.asarray(t, dtype=np.float64)
    return arr.reshape(-1), arr.ndim == 0


@dataclass(eq=False)
class Drive:
    """A simulated drive: sensor poses at the LiDAR rate and continuous-time motion.

    ``times`` (K,) s from 0 (the start of the standstill, if any); ``s`` (K,) metres along the path,
    monotone and unwrapped over laps; ``lap`` (K,) lap index from 0; ``speed`` (K,) m/s (planar,
    along the path); ``poses`` (K, 4, 4) sensor poses in the world (x forward, z up);
    ``lap_length_m`` the path's length; ``lap_scales`` (laps,) each lap's speed factor; ``path``
    the driven ``LoopPath``. The ``*_at`` methods evaluate the same motion at any times (array in,
    array out; a scalar time gives a single value) in the world frame — for motion-distorted sweeps
    and the IMU. Before 0 the car stands (start from rest) or extrapolates at its start speed;
    after the last sample it keeps its final speed.
    """

    times: FloatArray
    s: FloatArray
    lap: NDArray[np.int64]
    speed: FloatArray
    poses: FloatArray
    lap_length_m: float
    lap_scales: FloatArray
    config: DriveConfig
    path: LoopPath = field(repr=False)
    _motion: _Motion = field(repr=False)

    def __len__(self) -> int:
        return len(self.times)

    @property
    def positions(self) -> FloatArray:
        """Sensor positions (K, 3) in metres."""
        return np.asarray(self.poses[:, :3, 3], dtype=np.float64)

    @property
    def duration_s(self) -> float:
        """Time at which the car completes its last lap, in seconds."""
        return self._motion.t_end

    def trajectory(self) -> Trajectory3D:
        """The sampled sensor poses as a ``Trajectory3D`` (for TUM / KITTI output)."""
        return Trajectory3D(self.times, self.poses)

    def pose_at(self, t: ArrayLike) -> FloatArray:
        """Sensor poses (K, 4, 4) at times ``t`` (K,) in seconds (vectorised, closed form)."""
        tt, scalar = _as_times(t)
        out = self._motion.poses(tt)
        return out[0] if scalar else out

    def s_at(self, t: ArrayLike) -> FloatArray:
        """Distance along the path (K,) in metres at times ``t`` (K,), unwrapped over laps."""
        tt, scalar = _as_times(t)
        out = self._motion.s_state(tt)[0]
        return out[0] if scalar else out

    def velocity_at(self, t: ArrayLike) -> FloatArray:
        """World-frame velocity (K, 3) in m/s of the sensor at times ``t`` (K,)."""
        tt, scalar = _as_times(t)
        out = self._motion.velocity(tt)
        return out[0] if scalar else out

    def acceleration_at(self, t: ArrayLike) -> FloatArray:
        """World-frame acceleration (K, 3) in m/s² (gravity not included) at times ``t`` (K,)."""
        tt, scalar = _as_times(t)
        out = self._motion.acceleration(tt)
        return out[0] if scalar else out

    def angular_velocity_at(self, t: ArrayLike) -> FloatArray:
        """World-frame angular velocity (K, 3) in rad/s at times ``t`` (K,): ``Ṙ Rᵀ = [ω]×``."""
        tt, scalar = _as_times(t)
        out = self._motion.angular_velocity(tt)
        return out[0] if scalar else out


# --------------------------------------------------------------------------------------------------
# Simulation
# --------------------------------------------------------------------------------------------------


def _speed_programme(
    grid: FloatArray, length_m: float, config: DriveConfig, rng: np.random.Generator
) -> FloatArray:
    """Piecewise-constant target speed over one lap: ``speed_changes_per_lap`` change points at
    random arc lengths, each with a target speed uniform in [v_min, v_max] (periodic: the speed
    before the first change point is the last target)."""
    k = int(config.speed_changes_per_lap)
    points = np.sort(rng.uniform(0.0, length_m, size=k))
    targets = rng.uniform(config.v_min_mps, config.v_max_mps, size=k)
    idx = np.searchsorted(points, grid, side="right") - 1  # −1 before the first: wraps to last
    return targets[idx]


def simulate_drive(
    path_xy: ArrayLike,
    config: DriveConfig,
    rng: np.random.Generator,
    height_fn: HeightFn | None = None,
) -> Drive:
    """Drive ``config.laps`` laps around the closed path ``path_xy`` (N, 2), metres, from its first
    point in its point order.

    Each lap's speed limit is the steady-lap ``speed_profile`` scaled by a factor drawn from
    ``rng`` (``speed_scale_jitter``) and clipped to [v_min, v_max]; the acceleration and braking
    passes then run over all laps at once, so lap changes and the launch from rest (after
    ``start_standstill_s``) respect ``a_accel_mps2`` / ``a_brake_mps2``. ``height_fn`` maps planar
    points (K, 2) to road heights (K,) in metres (flat road at z = 0 when ``None``). The same
    ``rng`` state gives the same drive.
    """
    config.validate()
    path = LoopPath(path_xy, smoothing_m=config.smoothing_m)
    grid, step = _grid(path.length_m)
    kappa = path.curvature(grid)
    v_lim = _limit_speed(kappa, config.v_max_mps, config.a_lat_mps2, config.v_min_mps)
    v_lap = _periodic_profile(v_lim, step, config.a_accel_mps2, config.a_brake_mps2)

    laps = int(config.laps)
    j = config.speed_scale_jitter
    scales = 1.0 + j * rng.uniform(-1.0, 1.0, size=laps) if j > 0 else np.ones(laps)
    s_all = np.concatenate(
        [grid + k * path.length_m for k in range(laps)] + [[laps * path.length_m]]
    )
    # one limit node per grid point of every lap, plus the node that closes the last lap
    lap_limits = [np.clip(c * v_lap, config.v_min_mps, config.v_max_mps) for c in scales]
    if config.speed_changes_per_lap > 0:
        lap_limits = [
            np.minimum(lim, _speed_programme(grid, path.length_m, config, rng))
            for lim in lap_limits
        ]
    limits = np.concatenate(lap_limits + [lap_limits[-1][:1]])
    if config.starts_from_rest:
        limits[0] = 0.0
    # forward then backward over the whole unrolled drive: lap changes and the launch are smooth
    v_all = _backward_pass(
        _forward_pass(limits, s_all, config.a_accel_mps2), s_all, config.a_brake_mps2
    )

    motion = _Motion(
        path,
        s_all,
        v_all,
        config.start_standstill_s,
        height_fn,
        config.sensor_height_m,
        config.starts_from_rest,
    )
    n_samples = int(np.floor(motion.t_end * config.rate_hz + 1e-9)) + 1
    times = np.arange(n_samples) / config.rate_hz
    s, sd, _ = motion.s_state(times)
    speed = sd * np.linalg.norm(path.derivative(s, 1), axis=1)
    lap = np.clip(np.floor(s / path.length_m).astype(np.int64), 0, laps - 1)
    return Drive(
        times=times,
        s=s,
        lap=lap,
        speed=speed,
        poses=motion.poses(times),
        lap_length_m=path.length_m,
        lap_scales=np.asarray(scales, dtype=np.float64),
        config=config,
        path=path,
        _motion=motion,
    )
