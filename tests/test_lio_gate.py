"""The multitask controller inside the LIO back-end (issue 17): the deployment rules (forced
decisions, the 0.85 threshold, τ), the bias injection as a prior factor, the observation's
standardisation, the masked heads on forced points, and the generator form of the LIO step."""

from __future__ import annotations

import json
from collections.abc import Generator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gtsam
import numpy as np
import pytest
import torch

from adaptive_slam.errors import InputFormatError
from adaptive_slam.lio.decisions import (
    DecisionLog,
    DecisionRequest,
    HeuristicDecisions,
    KeyframeCandidate,
    LoopCandidate,
)
from adaptive_slam.lio.gate import (
    CONTEXT_FIELDS,
    TOKEN_FIELDS,
    GateAction,
    GateConfig,
    GateSession,
    ObservationStats,
    calibrate_loop_threshold,
)
from adaptive_slam.lio.graph import BiasPrior, KeyframeGraph, KeyframeState, pose_sigmas
from adaptive_slam.lio.imu import ImuNoiseModel, preintegrate
from adaptive_slam.sim.imu import ImuData

C = {name: i for i, name in enumerate(CONTEXT_FIELDS)}


# ------------------------------------------------------------------------- a scripted back-end
def _kf(moved: float, *, opt_ms: float = 1.0, stamp: float = 1.0) -> KeyframeCandidate:
    return KeyframeCandidate(
        sweep=1,
        stamp=stamp,
        delta_translation_m=moved,
        delta_rotation_rad=0.0,
        time_since_keyframe_s=0.1,
        speed_mps=10.0,
        inlier_ratio=0.9,
        fitness_m2=0.05,
        converged=True,
        iterations=5,
        n_keyframes=3,
        n_factors=7,
        last_optimisation_ms=opt_ms,
        loop_attempts=0,
    )


def _loop(radius: bool, sc: bool) -> LoopCandidate:
    return LoopCandidate(
        keyframe=9,
        sweep=20,
        stamp=60.0,
        radius_index=2 if radius else -1,
        radius_distance_m=3.0 if radius else float("inf"),
        radius_time_gap_s=50.0 if radius else 0.0,
        sc_index=4 if sc else -1,
        sc_distance=0.3 if sc else 1.0,
        sc_yaw_rad=0.1,
        sc_time_gap_s=45.0 if sc else 0.0,
        sc_distance_m=6.0 if sc else float("inf"),
        time_since_attempt_s=10.0,
        n_keyframes=10,
        n_factors=30,
        loop_attempts=0,
        loops_accepted=0,
    )


@dataclass
class _Graph:
    last_update_ms: float = 1.0


@dataclass
class ScriptedSlam:
    """What GateSession reads of LioSlam: ``process`` yields the scripted requests and
    records the answers; the pose / keyframe pose give Δp."""

    requests: list[Any]
    answers: list[Any] = field(default_factory=list)
    kf_poses: list[np.ndarray] = field(default_factory=lambda: [np.eye(4)])
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))
    imu: ImuData | None = None
    log: DecisionLog = field(default_factory=DecisionLog)
    loops: list[Any] = field(default_factory=list)
    graph: _Graph = field(default_factory=_Graph)
    bias_prior: BiasPrior | None = None
    hooks: Any = None

    def process(self, scan: Any) -> Generator[DecisionRequest, Any, np.ndarray]:
        for candidate in self.requests:
            self.answers.append((yield DecisionRequest(candidate, 0.0)))
        return self.pose

    def bias_estimate(self) -> np.ndarray | None:
        return None


@dataclass
class _Scan:
    stamp: float = 1.0
    times: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.1]))

    def __len__(self) -> int:
        return 2


def _run(slam: ScriptedSlam, actions: list[GateAction], **gate: Any) -> list[Any]:
    mode = gate.pop("mode", "threshold")
    session = GateSession(slam, GateConfig(**gate), mode=mode)
    it = iter(actions)
    points = []

    def policy(point: Any) -> GateAction:
        points.append(point)
        return next(it)

    session.step(_Scan(), policy)
    return points


# --------------------------------------------------------------------------- keyframe rules
def test_keyframe_rule_keeps_h_and_only_confident_rescues() -> None:
    # H (the 2 m / 0.4 rad pre-filter) keeps 2.5 m whatever the policy says, and says so
    slam = ScriptedSlam([_kf(2.5)])
    points = _run(slam, [GateAction(p_keyframe=0.0)])
    assert slam.answers == [True] and not points[0].live and points[0].reason == "heuristic"
    # a sweep H rejects is kept only when p_kf > 0.85 (strictly)
    for p, kept in ((0.9, True), (0.85, False), (0.5, False)):
        slam = ScriptedSlam([_kf(1.2)])
        points = _run(slam, [GateAction(p_keyframe=p)])
        assert points[0].live and slam.answers == [kept], p
    # the log says who decided
    assert slam.log.rows[-1]["gate_live"] == 1 and slam.log.rows[-1]["p_keyframe"] == 0.5


def test_keyframe_rule_falls_back_to_h_over_budget_and_without_the_head() -> None:
    slam = ScriptedSlam([_kf(1.2, opt_ms=500.0)])
    points = _run(slam, [GateAction(p_keyframe=1.0)])
    assert slam.answers == [False] and not points[0].live and points[0].reason == "budget"
    slam = ScriptedSlam([_kf(1.2)])
    points = _run(slam, [GateAction(p_keyframe=1.0)], keyframe_head=False)
    # without the keyframe head H is LIO-SAM's own 1 m rule, which keeps 1.2 m
    assert slam.answers == [True] and points[0].reason == "heuristic"


def test_sampled_keyframe_follows_the_action() -> None:
    slam = ScriptedSlam([_kf(1.2)])
    _run(slam, [GateAction(keep=True, p_keyframe=0.1)], mode="sample")
    assert slam.answers == [True]


# ------------------------------------------------------------------------------- loop rules
def test_loop_rule_is_max_of_the_two_streams_against_tau() -> None:
    kf = GateAction(p_keyframe=0.0)
    # both streams offered; the retrieval stream's larger confidence wins
    slam = ScriptedSlam([_kf(2.5), _loop(True, True)])
    points = _run(slam, [kf, GateAction(u_loop=0.6), GateAction(u_loop=0.8)], loop_threshold=0.7)
    assert [p.kind for p in points] == ["keyframe", "loop_direct", "loop_retrieval"]
    assert slam.answers[1] == "scan_context"
    # below τ on both: no attempt
    slam = ScriptedSlam([_kf(2.5), _loop(True, True)])
    _run(slam, [kf, GateAction(u_loop=0.6), GateAction(u_loop=0.65)], loop_threshold=0.7)
    assert slam.answers[1] == "none"
    # the direct stream alone, at τ exactly: attempted (≥ τ)
    slam = ScriptedSlam([_kf(2.5), _loop(True, False)])
    _run(slam, [kf, GateAction(u_loop=0.7)], loop_threshold=0.7)
    assert slam.answers[1] == "radius"
    # loop cues reach the context only on loop points
    assert points[0].raw_context[C["loop_cues_present"]] == 0.0
    assert points[1].raw_context[C["loop_cues_present"]] == 1.0
    assert points[1].raw_context[C["candidate_distance_m"]] == 3.0
    assert points[2].raw_context[C["candidate_distance_m"]] == 6.0


def test_loop_without_the_head_is_h_and_no_point() -> None:
    slam = ScriptedSlam([_kf(2.5), _loop(True, True)])
    points = _run(slam, [GateAction()], loop_head=False, keyframe_head=False)
    assert len(points) == 1 and slam.answers[1] == HeuristicDecisions().attempt_loop(
        _loop(True, True)
    )


def test_tau_calibration_maximises_f1() -> None:
    u = np.array([0.1, 0.2, 0.6, 0.7, 0.9])
    v = np.array([0, 0, 1, 0, 1], bool)
    assert calibrate_loop_threshold(u, v) == 0.6  # F1 0.8 at 0.6 and at 0.9 (0.67)
    assert calibrate_loop_threshold(u, np.zeros(5, bool)) == 0.5


# ------------------------------------------------------------------------------- the bias
def test_bias_smoothing_hold_clip_and_injection() -> None:
    slam = ScriptedSlam([])
    stats = ObservationStats.identity(np.ones(6))  # the head's units = m/s², rad/s here
    session = GateSession(slam, GateConfig(smoothing=0.5), stats)
    first = np.array([0.02, 0.0, 0.0, 1e-3, 0.0, 0.0])
    session.update_bias(first, 0.0)
    assert np.allclose(session.smoothed, first) and slam.bias_prior is not None
    assert np.allclose(slam.bias_prior.acc, first[:3]) and slam.bias_prior.sigmas == (0.02, 1e-3)
    session.update_bias(first + np.array([0.02, 0, 0, 0, 0, 0]), 0.1)
    assert np.isclose(session.smoothed[0], 0.03)  # α b̃⁻ + (1 − α) b̂
    session.update_bias(first + np.array([1.0, 0, 0, 0, 0, 0]), 0.2)  # a jump: held
    assert np.isclose(session.smoothed[0], 0.03) and session.bias_anomalies == 1
    clipped = GateSession(ScriptedSlam([]), GateConfig(bias_clip=(0.01, 1e-4)), stats)
    clipped.update_bias(first, 0.0)
    assert clipped.smoothed[0] == 0.01 and clipped.smoothed[3] == 1e-4
    off = GateSession(ScriptedSlam([]), GateConfig(inject_bias=False), stats)
    off.update_bias(first, 0.0)
    assert off.slam.bias_prior is None


def _imu_at_rest(bias_acc: np.ndarray, seconds: float = 2.0) -> ImuData:
    t = np.arange(0.0, seconds, 0.01)
    acc = np.tile(np.array([0.0, 0.0, 9.81]) + bias_acc, (len(t), 1))
    zeros = np.zeros((len(t), 3))
    return ImuData(t, acc, zeros.copy(), np.tile(bias_acc, (len(t), 1)), zeros.copy())


def test_bias_prior_is_a_factor_on_the_bias_state() -> None:
    # an IMU graph at rest whose accelerometer reads a 0.05 m/s² bias along x: the anchored
    # poses say it does not move, so the graph attributes the reading to the bias; a tight
    # prior at another value moves the estimate to that value
    params = ImuNoiseModel().params(9.81)
    imu = _imu_at_rest(np.array([0.05, 0.0, 0.0]))

    def final_bias(prior: BiasPrior | None) -> float:
        graph = KeyframeGraph(use_imu=True, prior_acc_bias_sigma=1.0, prior_gyro_bias_sigma=1.0)
        zero = np.zeros(3)
        graph.add_first(KeyframeState(np.eye(4), zero, zero, zero))
        before = graph.n_factors
        for k in range(1, 10):
            pim = preintegrate(params, imu, 0.1 * (k - 1), 0.1 * k, graph.state(k - 1).bias())
            graph.add_anchored(
                KeyframeState(np.eye(4), zero, zero, zero), pose_sigmas(1e-4, 1e-4), pim, prior
            )
        assert graph.n_factors - before == 9 * (3 if prior is not None else 2)
        return float(graph.state(9).acc_bias[0])

    assert abs(final_bias(None) - 0.05) < 0.01
    tight = BiasPrior(np.array([0.0, 0.0, 0.0]), np.zeros(3), (1e-4, 1e-5))
    assert abs(final_bias(tight)) < 0.005
    assert isinstance(tight.factor(gtsam.symbol("b", 0)), gtsam.PriorFactorConstantBias)


# -------------------------------------------------------------------------- standardisation
def test_observation_standardisation_and_round_trip(tmp_path: Path) -> None:
    n = len(CONTEXT_FIELDS)
    stats = ObservationStats(
        token_mean=np.full(len(TOKEN_FIELDS), 1.0),
        token_std=np.full(len(TOKEN_FIELDS), 2.0),
        context_mean=np.full(n, 10.0),
        context_std=np.full(n, 5.0),
        bias_std=np.ones(6),
    )
    raw = np.full(n, 20.0)
    raw[C["dp_m"]] = 1e6  # clipped symmetrically
    raw[C["kind_keyframe"]] = 1.0  # flags stay raw
    raw[C["loop_cues_present"]] = 0.0  # an absent group is zero
    raw[C["smoothed_bias_present"]] = 1.0
    out = stats.context(raw, clip=5.0)
    assert out[C["speed_mps"]] == 2.0 and out[C["dp_m"]] == 5.0
    assert out[C["kind_keyframe"]] == 1.0 and out[C["loop_cues_present"]] == 0.0
    assert out[C["candidate_distance_m"]] == 0.0 and out[C["smoothed_acc_x"]] == 2.0
    assert np.allclose(stats.tokens(np.full((2, 7), 3.0), 5.0), 1.0)
    stats.save(tmp_path / "s.json")
    again = ObservationStats.load(tmp_path / "s.json")
    assert np.allclose(again.context(raw, 5.0), out)
    (tmp_path / "bad.json").write_text(json.dumps({"token_mean": [0]}))
    with pytest.raises(InputFormatError, match="bad.json"):
        ObservationStats.load(tmp_path / "bad.json")


# --------------------------------------------------------------------- masked heads in PPO
def test_masked_head_adds_nothing_to_the_ratio_or_the_gradients() -> None:
    from adaptive_slam.modules import BernoulliHeads, SharedTemporalEncoder, ppo_actor_tdmodule
    from adaptive_slam.modules.tdmodules import MASKED_LOGIT
    from tensordict import TensorDict
    from tensordict.nn import set_composite_lp_aggregate

    torch.manual_seed(0)
    enc = SharedTemporalEncoder(7, len(CONTEXT_FIELDS), d_model=8, n_heads=2)
    heads = BernoulliHeads(enc.policy_readout.out_features)
    with set_composite_lp_aggregate(False):
        actor = ppo_actor_tdmodule(enc, heads, mask_key="action_mask")
        td = TensorDict(
            {
                "imu": torch.randn(4, 16, 7),
                "imu_mask": torch.ones(4, 16, dtype=torch.bool),
                "context": torch.randn(4, len(CONTEXT_FIELDS)),
                "action_mask": torch.tensor([[False, False]] * 4),
            },
            batch_size=[4],
        )
        out = actor(td.clone())
        for name in ("keyframe", "loop"):
            assert torch.all(out["params", name, "logits"] == MASKED_LOGIT)
            assert torch.all(out["action", name] == 0.0)  # a masked head says no
        lp = out["action", "keyframe_log_prob"] + out["action", "loop_log_prob"]
        assert torch.all(lp.abs() < 1e-3)
        # no gradient reaches the heads or the encoder through a masked step's log-prob
        params = [*heads.parameters(), *enc.parameters()]
        grads = torch.autograd.grad(lp.sum(), params, allow_unused=True)
        assert all(g is None or torch.all(g == 0) for g in grads)
        # a live keyframe head decides where its mask is True
        td["action_mask"] = torch.tensor([[True, False]] * 4)
        live = actor(td.clone())
        assert torch.all(live["params", "keyframe", "logits"] != MASKED_LOGIT)
        assert torch.all(live["params", "loop", "logits"] == MASKED_LOGIT)
        lp = live["action", "keyframe_log_prob"].sum()
        assert any(
            g is not None and torch.any(g != 0)
            for g in torch.autograd.grad(lp, params, allow_unused=True)
        )


# ------------------------------------------------------------------ on a tiny simulated drive
@pytest.fixture(scope="module")
def tiny_drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """30 sweeps of a 64 × 256 LiDAR along the S-curve through the urban world."""
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from test_lio import TINY_LIDAR, TINY_WORLD
    from test_lio_data import _write_kitti_poses

    from adaptive_slam.sim.urban_drive import simulate_urban_drive

    tmp = tmp_path_factory.mktemp("gate_drive")
    out = tmp / "drive"
    simulate_urban_drive(
        _write_kitti_poses(tmp / "poses.txt"),
        out,
        frames=30,
        seed=1,
        lidar=TINY_LIDAR,
        urban=TINY_WORLD,
    )
    return out


def test_process_driven_by_hand_is_step(tiny_drive: Path) -> None:
    from adaptive_slam.datasets.lio_sequence import read_lio_sequence
    from adaptive_slam.lio.slam import LioConfig, LioSlam

    seq = read_lio_sequence(tiny_drive)
    a, b = LioSlam(seq.imu, LioConfig()), LioSlam(seq.imu, LioConfig())
    h = HeuristicDecisions()
    kinds = []
    for i in range(20):
        a.step(seq.scan(i))
        gen = b.process(seq.scan(i))
        try:
            request = next(gen)
            while True:
                kinds.append(type(request.candidate).__name__)
                answer = (
                    h.keyframe(request.candidate)
                    if isinstance(request.candidate, KeyframeCandidate)
                    else h.attempt_loop(request.candidate)
                )
                b.log.record(request, answer)
                request = gen.send(answer)
        except StopIteration:
            pass
    assert kinds.count("KeyframeCandidate") == 19  # one per sweep after the first
    assert np.array_equal(a.trajectory()[1], b.trajectory()[1])
    assert [r["decision"] for r in a.log.rows] == [r["decision"] for r in b.log.rows]


def test_env_masks_forced_points_and_supervises_the_bias(tiny_drive: Path) -> None:
    from adaptive_slam.datasets.lio_sequence import read_lio_sequence
    from adaptive_slam.envs.lio_gate import LIO_REWARD, LioGateEnv, bias_at, compute_statistics
    from adaptive_slam.lio.slam import LioConfig

    seq = read_lio_sequence(tiny_drive)
    sources = [("tiny", seq)]
    gate = GateConfig()
    stats = compute_statistics(sources, LioConfig(), gate, LIO_REWARD, None)
    env = LioGateEnv(sources, stats, gate=gate, max_sweeps=None)
    td = env.reset()
    masks, r_kf, targets = [], [], []
    while True:
        td["keyframe"] = torch.tensor([0.0])  # never rescue: H's 2 m rule decides
        td["loop"] = torch.tensor([0.0])
        masks.append(td["action_mask"].clone())
        targets.append(td["bias_target"].clone())
        out = env.step(td)
        r_kf.append(float(out["next", "reward_keyframe"]))
        if bool(out["next", "done"]):
            break
        td = out["next"]
    masks_t = torch.stack(masks)
    live = masks_t[:, 0].numpy()
    assert live.any() and (~live).any()  # H forces some points, the policy decides others
    # a forced point earns nothing; a live skip the standardised paper reward of a = 0
    mean, std = stats.reward_keyframe
    assert all(r == 0.0 for r, m in zip(r_kf, live, strict=True) if not m)
    assert all(np.isclose(r, -mean / std) for r, m in zip(r_kf, live, strict=True) if m)
    assert not masks_t[:, 1].any()  # no revisit on this drive: no loop point is live
    slam = env.session.slam
    # the keyframes are H's: one per 2 m (the pre-filter) + the first
    assert len(slam.kf_poses) == 1 + int((~live).sum())
    truth = bias_at(seq, float(seq.stamps[1])) / stats.bias_std
    assert np.allclose(targets[0].numpy(), truth, atol=1e-5)
    assert env.session.counts["keyframe_points"] == len(seq) - 1

    # the accuracy term (ours, off by default): every keyframe point, forced or not, gets
    # minus the growth of the sweep's position error; summed over the episode, minus its last
    # error (the increments telescope)
    env = LioGateEnv(sources, stats, gate=gate, max_sweeps=None, accuracy_weight=1.0)
    td = env.reset()
    forced_total = live_total = 0.0
    while True:
        td["keyframe"] = torch.tensor([0.0])
        td["loop"] = torch.tensor([0.0])
        out = env.step(td)
        r = float(out["next", "reward_keyframe"])
        if bool(td["action_mask"][0]):
            live_total += r + mean / std  # less the paper's part of a live skip
        else:
            forced_total += r
        if bool(out["next", "done"]):
            break
        td = out["next"]
    assert forced_total != 0.0
    assert np.isclose(forced_total + live_total, -env._drift, atol=1e-4)


def test_lio_command_with_a_trained_controller(
    tiny_drive: Path, tmp_path: Path, capsys: Any
) -> None:
    """``train experiment=multitask_lio debug=smoke`` writes a checkpoint that ``lio
    --controller`` deploys; ``--heads none`` is the heuristic back-end itself; the controller's
    flags without a controller, or a folder that is no checkpoint, exit 2 with one line."""
    import logging

    from adaptive_slam.cli import main

    run = tmp_path / "train"
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    try:
        args = ["train", "experiment=multitask_lio", "debug=smoke", f"hydra.run.dir={run}"]
        assert main(args) == 0
    finally:
        # Hydra's logging set-up points the root logger at this test's captured stderr, which
        # closes with the test: later tests' loggers would write into a closed stream
        root.handlers[:] = handlers
        root.setLevel(level)
    ckpt = run / "checkpoints" / "last"
    base = ["lio", "--data", str(tiny_drive), "--frames", "20"]
    assert main([*base, "--out", str(tmp_path / "plain")]) == 0
    assert (
        main([*base, "--controller", str(ckpt), "--heads", "none", "--out", str(tmp_path / "none")])
        == 0
    )
    assert (tmp_path / "plain" / "trajectory.tum").read_text() == (
        tmp_path / "none" / "trajectory.tum"
    ).read_text()
    assert main([*base, "--controller", str(ckpt), "--out", str(tmp_path / "full")]) == 0
    metrics = json.loads((tmp_path / "full" / "metrics.json").read_text())
    ctrl = metrics["controller"]
    assert ctrl["heads"] == "full" and ctrl["keyframe_threshold"] == 0.85
    assert ctrl["keyframe_points"] == 19 and ctrl["bias_updates"] + ctrl["bias_anomalies"] == 19
    assert "bias_rmse_head" in metrics and "bias_rmse_backend" in metrics
    rows = (tmp_path / "full" / "decisions.csv").read_text().splitlines()
    assert "gate_live" in rows[0] and "p_keyframe" in rows[0]
    capsys.readouterr()
    assert main([*base, "--loop-threshold", "0.3", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--controller" in err[0]
    assert main([*base, "--controller", str(tmp_path), "--out", str(tmp_path / "y")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(tmp_path) in err[0]
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_point_rewards_per_branch() -> None:
    """r^lc on a live loop point (V from the verification), r^kf on a live keyframe point, zero
    on a forced one; standardised with the statistics and clipped."""
    from adaptive_slam.envs.lio_gate import LIO_REWARD, point_rewards
    from adaptive_slam.lio.gate import DecisionPoint

    stats = ObservationStats.identity()
    stats.reward_keyframe, stats.reward_loop = (0.1, 0.5), (0.2, 0.4)

    def point(kind: str, live: bool) -> DecisionPoint:
        return DecisionPoint(
            kind=kind,  # type: ignore[arg-type]
            live=live,
            heuristic=False,
            reason="" if live else "heuristic",
            imu=np.zeros((16, 7), np.float32),
            imu_mask=np.zeros(16, bool),
            context=np.zeros(len(CONTEXT_FIELDS), np.float32),
            raw_context=np.zeros(len(CONTEXT_FIELDS)),
            motion_m=1.5,
            motion_rad=0.0,
            quality=0.9,
            stamp=0.0,
        )

    r = LIO_REWARD
    kf, lc, v = point_rewards(point("keyframe", True), True, False, None, 0.0, r, stats)
    assert np.isclose(kf, (1.5 + 0.45 - 1.45 - 0.1) / 0.5) and lc == 0.0 and v is None
    passed = {"accepted": True, "fitness_m2": 0.1}
    kf, lc, v = point_rewards(point("loop_direct", True), False, True, passed, 0.0, r, stats)
    assert kf == 0.0 and np.isclose(lc, (1.0 - 0.2 - 0.2) / 0.4) and v is True
    failed = {"accepted": False, "fitness_m2": 1.0}
    _, lc, v = point_rewards(point("loop_retrieval", True), False, True, failed, 0.0, r, stats)
    assert np.isclose(lc, (-0.2 - 0.2) / 0.4) and v is False
    _, lc, _ = point_rewards(point("loop_direct", True), False, False, None, 0.0, r, stats)
    assert np.isclose(lc, -0.2 / 0.4)  # no trigger: a^lc = 0, only the standardisation's offset
    assert point_rewards(point("keyframe", False), True, False, None, 0.0, r, stats)[:2] == (0, 0)
    kf, _, _ = point_rewards(point("keyframe", False), False, False, None, 0.01, r, stats, 100.0)
    assert np.isclose(kf, -1.0)  # the drift term reaches forced points too
    kf, _, _ = point_rewards(point("keyframe", False), False, False, None, 1.0, r, stats, 100.0)
    assert kf == -5.0  # clipped at r_max
