"""Where an environment's scans come from: a recorded 2D log or the simulated hallway loop.

A :class:`ScanSource` yields one episode of scans at a time. Each scan comes with an info dict
that carries ground truth for evaluation only (``gt_pose``, when known) and bookkeeping
(``timestamp`` in seconds, ``index`` in the log); an environment never puts it into an
observation or a reward.
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from adaptive_slam.datasets.log import ScanLog
from adaptive_slam.errors import AdaptiveSlamError, ConfigError
from adaptive_slam.geometry.trajectory import Trajectory2D
from adaptive_slam.sim.room2d import SimulatedRun, World2D, make_room_and_hallway, simulate_run

FloatArray = NDArray[np.float64]


@runtime_checkable
class ScanSource(Protocol):
    """One episode of scans at a time: ``reset(seed)`` starts a new episode (``None``: the
    source's own next episode), ``next()`` returns ``(scan, info)`` or ``None`` at the end of the
    episode, ``initial_pose()`` the ground-truth pose of the episode's first scan when known (for
    a localizer's initialisation; ``None`` otherwise)."""

    def reset(self, seed: int | None = None) -> None: ...

    def next(self) -> tuple[Any, dict[str, Any]] | None: ...

    def initial_pose(self) -> FloatArray | None: ...


class ScanLogSource:
    """Episodes over a 2D :class:`ScanLog`: the scans from a start index, at most ``max_scans``
    of them (default all). ``reference_poses`` — an (N, 3) array of [x, y, θ] or a
    :class:`Trajectory2D`, one pose per scan of the log — is the ground truth in the info dicts;
    without it each scan's ``logged_pose`` is used where the log has one. With ``random_start``
    every episode starts at a uniformly drawn index that leaves ``max_scans`` scans (seeded by
    ``reset``); otherwise at scan 0."""

    def __init__(
        self,
        log: ScanLog,
        reference_poses: ArrayLike | Trajectory2D | None = None,
        max_scans: int | None = None,
        random_start: bool = False,
    ) -> None:
        if len(log) == 0:
            raise ConfigError(f"scan log {log.path} has no scans")
        if max_scans is not None and max_scans < 1:
            raise ConfigError(f"max_scans must be >= 1, got {max_scans}")
        self.log = log
        self.max_scans = max_scans
        self.random_start = random_start
        self._reference: FloatArray | None = None
        if reference_poses is not None:
            poses = (
                reference_poses.poses
                if isinstance(reference_poses, Trajectory2D)
                else np.asarray(reference_poses, dtype=float)
            )
            if poses.shape != (len(log), 3):
                raise ConfigError(
                    f"reference_poses must have shape ({len(log)}, 3) for {log.path}, "
                    f"got {poses.shape}"
                )
            self._reference = poses
        self._rng = np.random.default_rng()
        self._start = 0
        self._pos = 0
        self._stop = 0
        self.reset(0)

    def __len__(self) -> int:
        """Scans per episode."""
        return len(self.log) if self.max_scans is None else min(self.max_scans, len(self.log))

    def reset(self, seed: int | None = None) -> None:
        """Start an episode (``seed`` reseeds the start-index draw; ``None`` continues it)."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        length = len(self)
        last_start = len(self.log) - length
        self._start = int(self._rng.integers(0, last_start + 1)) if self.random_start else 0
        self._pos = self._start
        self._stop = self._start + length

    def _gt(self, k: int) -> FloatArray | None:
        if self._reference is not None:
            return np.asarray(self._reference[k], dtype=float).copy()
        logged = self.log[k].logged_pose
        return None if logged is None else np.asarray(logged, dtype=float).copy()

    def next(self) -> tuple[Any, dict[str, Any]] | None:
        """The next scan of the episode and its info dict, or ``None`` after the last."""
        if self._pos >= self._stop:
            return None
        k = self._pos
        self._pos += 1
        scan = self.log[k]
        info: dict[str, Any] = {"index": k, "timestamp": float(scan.timestamp)}
        gt = self._gt(k)
        if gt is not None:
            info["gt_pose"] = gt
        return scan, info

    def initial_pose(self) -> FloatArray | None:
        """Ground-truth pose [x, y, θ] of the episode's first scan, or ``None``."""
        return self._gt(self._start)


class SimulatedHallwaySource:
    """Episodes of the simulated laboratory-and-hallway loop (``sim.room2d``): one loop (about
    312 scans, or ``max_scans``) of ``make_room_and_hallway(world_seed)`` driven at ``speed_mps``
    with scans at ``scan_rate_hz``. Each episode simulates new range and odometry noise from its
    seed (``reset(seed)``; ``reset(None)`` takes the next of ``seed``, ``seed + 1``, ...); the
    world's layout stays fixed. The last ``cache_size`` simulated runs are kept, so a repeated
    seed costs nothing."""

    def __init__(
        self,
        seed: int = 0,
        max_scans: int | None = None,
        world_seed: int = 0,
        speed_mps: float = 0.3,
        scan_rate_hz: float = 2.5,
        cache_size: int = 4,
    ) -> None:
        if max_scans is not None and max_scans < 1:
            raise ConfigError(f"max_scans must be >= 1, got {max_scans}")
        self.world: World2D = make_room_and_hallway(world_seed)
        self.max_scans = max_scans
        self.speed_mps = speed_mps
        self.scan_rate_hz = scan_rate_hz
        self.cache_size = max(int(cache_size), 1)
        self._next_seed = seed
        self._cache: OrderedDict[int, SimulatedRun] = OrderedDict()
        self.run: SimulatedRun | None = None
        self._inner: ScanLogSource | None = None
        self.seed: int | None = None

    def _simulate(self, seed: int) -> SimulatedRun:
        if seed in self._cache:
            self._cache.move_to_end(seed)
            return self._cache[seed]
        run = simulate_run(
            self.world,
            n_scans=self.max_scans,
            seed=seed,
            speed_mps=self.speed_mps,
            scan_rate_hz=self.scan_rate_hz,
        )
        self._cache[seed] = run
        while len(self._cache) > self.cache_size:
            self._cache.popitem(last=False)
        return run

    def reset(self, seed: int | None = None) -> None:
        """Start an episode with the noise of ``seed`` (``None``: the source's next seed)."""
        if seed is None:
            seed = self._next_seed
        self._next_seed = seed + 1
        self.seed = seed
        self.run = self._simulate(seed)
        log = ScanLog(self.run.scans, path=Path(self.world.name))
        self._inner = ScanLogSource(log, reference_poses=self.run.ground_truth)

    def _source(self) -> ScanLogSource:
        if self._inner is None:
            raise AdaptiveSlamError("SimulatedHallwaySource: call reset() before next()")
        return self._inner

    def next(self) -> tuple[Any, dict[str, Any]] | None:
        """The next simulated scan and its info dict (``gt_pose`` the true pose), or ``None``."""
        return self._source().next()

    def initial_pose(self) -> FloatArray | None:
        """The true pose of the episode's first scan (``None`` before the first reset)."""
        return None if self._inner is None else self._inner.initial_pose()
