"""The LIO back-end's decision points as hooks a controller can take over.

Two decisions, each taken on a small frozen record of every input it may use:

- ``keyframe(candidate)``: is this sweep a keyframe? (:class:`KeyframeCandidate`)
- ``attempt_loop(candidate)``: verify a loop for this keyframe, and with which retrieved match?
  (:class:`LoopCandidate`)

:class:`HeuristicDecisions` is the default: LIO-SAM's rules plus a registration-quality term.
Geometric verification (ICP fitness ≤ 0.3 and converged) stays the final authority on a loop
and is no hook. :class:`DecisionLog` records every decision with all its inputs and, for loops,
the verification's outcome (decisions.csv), and the time the hooks took.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any, Literal, Protocol

LoopChoice = Literal["none", "radius", "scan_context"]


@dataclass(frozen=True)
class KeyframeCandidate:
    """Inputs of the keyframe decision for one sweep. Increments are from the last keyframe
    (``delta_translation_m``, ``delta_rotation_rad``: angle of the relative rotation);
    registration quality of the sweep against the local map: ``inlier_ratio`` (share of its
    downsampled points within ``inlier_distance_m`` of the map after alignment),
    ``fitness_m2`` (mean squared distance of those inliers), ``converged``, ``iterations``;
    system load: ``n_keyframes``, ``n_factors`` and ``last_optimisation_ms`` of the graph,
    ``loop_attempts`` so far; ``time_since_keyframe_s``, ``speed_mps`` (front-end estimate)."""

    sweep: int
    stamp: float
    delta_translation_m: float
    delta_rotation_rad: float
    time_since_keyframe_s: float
    speed_mps: float
    inlier_ratio: float
    fitness_m2: float
    converged: bool
    iterations: int
    n_keyframes: int
    n_factors: int
    last_optimisation_ms: float
    loop_attempts: int


@dataclass(frozen=True)
class LoopCandidate:
    """Inputs of the loop decision for a new keyframe: the LIO-SAM radius search's nearest older
    keyframe (``radius_index`` −1 when none is within the search radius and old enough; its
    estimated ``radius_distance_m`` and ``radius_time_gap_s``) and the Scan Context retrieval's
    best older keyframe (``sc_index`` −1 when none is eligible; ``sc_distance``, ``sc_yaw_rad``,
    ``sc_time_gap_s``, and ``sc_distance_m`` its estimated distance); ``time_since_attempt_s``
    since the last attempt; graph size and ``loop_attempts`` / ``loops_accepted`` so far."""

    keyframe: int
    sweep: int
    stamp: float
    radius_index: int
    radius_distance_m: float
    radius_time_gap_s: float
    sc_index: int
    sc_distance: float
    sc_yaw_rad: float
    sc_time_gap_s: float
    sc_distance_m: float
    time_since_attempt_s: float
    n_keyframes: int
    n_factors: int
    loop_attempts: int
    loops_accepted: int


class Decisions(Protocol):
    """What a controller implements to take over the back-end's decisions."""

    def keyframe(self, candidate: KeyframeCandidate) -> bool:
        """Whether the sweep becomes a keyframe."""
        ...

    def attempt_loop(self, candidate: LoopCandidate) -> LoopChoice:
        """Which retrieved match to verify (``"none"``: no attempt)."""
        ...


@dataclass(frozen=True)
class HeuristicDecisions:
    """LIO-SAM's rules (the heuristic H of the multitask paper).

    Keyframe: the sweep moved ``min_translation_m`` (1.0 m) or turned ``min_rotation_rad``
    (0.2 rad) from the last keyframe (LIO-SAM's surroundingkeyframeAddingDistThreshold /
    AngleThreshold), **and** its registration is trustworthy: ``inlier_ratio`` ≥
    ``min_inlier_ratio`` (0.5) and converged — the registration-quality term: a badly registered
    sweep is not frozen into the map and the graph, the next good sweep is taken instead; after
    ``force_translation_m`` (5 m) without a keyframe one is taken regardless, so the graph keeps
    up when the scene stays poor.

    Loop attempt: at most one per ``min_interval_s`` (1 s, LIO-SAM's loopClosureFrequency); the
    radius candidate (the nearest keyframe within ``radius_m`` = 15 m that is ≥
    ``min_time_gap_s`` = 30 s older, LIO-SAM's historyKeyframeSearchRadius / TimeDiff) first,
    else the Scan Context match when its distance is ≤ ``sc_threshold`` and it is as old."""

    min_translation_m: float = 1.0
    min_rotation_rad: float = 0.2
    min_inlier_ratio: float = 0.5
    force_translation_m: float = 5.0
    radius_m: float = 15.0
    min_time_gap_s: float = 30.0
    min_interval_s: float = 1.0
    sc_threshold: float = 0.2

    def keyframe(self, candidate: KeyframeCandidate) -> bool:
        c = candidate
        moved = c.delta_translation_m >= self.min_translation_m
        turned = c.delta_rotation_rad >= self.min_rotation_rad
        good = c.converged and c.inlier_ratio >= self.min_inlier_ratio
        return ((moved or turned) and good) or c.delta_translation_m >= self.force_translation_m

    def attempt_loop(self, candidate: LoopCandidate) -> LoopChoice:
        c = candidate
        if c.time_since_attempt_s < self.min_interval_s:
            return "none"
        if (
            c.radius_index >= 0
            and c.radius_distance_m <= self.radius_m
            and c.radius_time_gap_s >= self.min_time_gap_s
        ):
            return "radius"
        if (
            c.sc_index >= 0
            and c.sc_distance <= self.sc_threshold
            and c.sc_time_gap_s >= self.min_time_gap_s
        ):
            return "scan_context"
        return "none"


@dataclass(frozen=True)
class DecisionRequest:
    """A decision the LIO system waits for (``LioSlam.process`` yields it): the ``candidate``
    (:class:`KeyframeCandidate` or :class:`LoopCandidate`) and ``started``, the
    ``time.perf_counter()`` at which its assembly began (the hook's cost is measured from it)."""

    candidate: KeyframeCandidate | LoopCandidate
    started: float


@dataclass
class DecisionLog:
    """Every decision with its inputs, in the order taken, and the hooks' cost: ``rows`` (one
    dict per decision: ``kind``, the candidate's fields, ``decision`` and, for loops, the
    verification's fields filled in by :meth:`verified`), ``hook_ms`` (wall time of each hook
    call with the candidate's assembly and its recording)."""

    rows: list[dict[str, Any]] = field(default_factory=list)
    hook_ms: list[float] = field(default_factory=list)

    def keyframe(self, hooks: Decisions, candidate: KeyframeCandidate, started: float) -> bool:
        """Ask ``hooks`` about a keyframe candidate assembled since ``started``
        (``time.perf_counter()``) and record it."""
        decision = bool(hooks.keyframe(candidate))
        self.record(DecisionRequest(candidate, started), decision)
        return decision

    def loop(self, hooks: Decisions, candidate: LoopCandidate, started: float) -> LoopChoice:
        """Ask ``hooks`` about a loop candidate assembled since ``started`` and record it."""
        choice = hooks.attempt_loop(candidate)
        if choice not in ("none", "radius", "scan_context"):
            raise ValueError(f"attempt_loop returned {choice!r}: use none, radius or scan_context")
        self.record(DecisionRequest(candidate, started), choice)
        return choice

    def ask(self, hooks: Decisions, request: DecisionRequest) -> bool | LoopChoice:
        """Ask ``hooks`` about ``request`` (either kind) and record the answer."""
        if isinstance(request.candidate, KeyframeCandidate):
            return self.keyframe(hooks, request.candidate, request.started)
        return self.loop(hooks, request.candidate, request.started)

    def record(self, request: DecisionRequest, decision: bool | LoopChoice, **extra: Any) -> None:
        """Record a decision taken on ``request`` (by whatever took it), with ``extra`` fields
        (a learned controller's probabilities, whether it was forced, …); the hook's cost runs
        from ``request.started`` to now."""
        c = request.candidate
        if isinstance(c, KeyframeCandidate):
            row = {"kind": "keyframe", **asdict(c), "decision": int(bool(decision))}
        else:
            row = {"kind": "loop", **asdict(c), "decision": decision}
        row.update(extra)
        self.rows.append(row)
        self.hook_ms.append(1e3 * (time.perf_counter() - request.started))

    def verified(self, **outcome: Any) -> None:
        """Add the verification's outcome (fitness, converged, accepted, …) to the last row."""
        self.rows[-1].update(outcome)
