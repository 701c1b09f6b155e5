"""Tests of the loop-closure diagnostics against a reference (``adaptive_slam.slam2d.diagnostics``):
hand-built keyframe sets where the wrong closures and the revisits beyond the radius are known."""

from __future__ import annotations

import numpy as np

from adaptive_slam.geometry import se2
from adaptive_slam.geometry.trajectory import Trajectory2D
from adaptive_slam.slam2d.diagnostics import loop_diagnostics, reference_at


def square_loop(n_side: int = 10, side_m: float = 10.0) -> np.ndarray:
    """Keyframe poses around a square, counter-clockwise, ending back at the start."""
    poses = []
    step = side_m / n_side
    x, y, th = 0.0, 0.0, 0.0
    for _side in range(4):
        for _ in range(n_side):
            poses.append((x, y, th))
            x, y = x + step * np.cos(th), y + step * np.sin(th)
        th += np.pi / 2
    poses.append((x, y, th))
    return np.array(poses)


def test_reference_at_picks_the_nearest_time_within_the_tolerance() -> None:
    ref = Trajectory2D(np.array([0.0, 1.0, 2.0]), np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.5]]))
    poses, valid = reference_at(ref, np.array([1.004, 1.9995, 0.5, 7.0]), max_time_diff_s=0.01)
    assert valid.tolist() == [True, True, False, False]
    np.testing.assert_array_equal(poses[0], [1, 0, 0])
    np.testing.assert_array_equal(poses[1], [2, 0, 0.5])
    assert np.isnan(poses[2:]).all()


def test_wrong_closures_are_those_off_the_reference() -> None:
    ref = square_loop()  # 41 keyframes, the last back at the first's position
    scans = np.arange(len(ref), dtype=np.int64) * 3
    last = len(ref) - 1

    def truth(i: int) -> np.ndarray:
        return se2.between(ref[i], ref[last])

    off_by_half_metre = se2.compose(truth(1), np.array([0.5, 0.0, 0.0]))
    turned = se2.compose(truth(2), np.array([0.0, 0.0, np.radians(4.0)]))
    loops = [(0, last, truth(0)), (1, last, off_by_half_metre), (2, last, turned)]
    diag = loop_diagnostics(
        loops, ref, ref, scans, min_separation=30, search_radius_m=5.0, wrong_m=0.3, wrong_deg=3.0
    )
    assert diag.n_loops_checked == 3
    assert [(w[0], w[1], w[2], w[3]) for w in diag.wrong_loops] == [
        (1, last, 3, 3 * last),
        (2, last, 6, 3 * last),
    ]
    assert diag.wrong_loops[0][4] == 0.5 and diag.wrong_loops[1][5] == 4.0
    # a keyframe without a reference pose is not checked
    ref_missing = ref.copy()
    ref_missing[1] = np.nan
    diag = loop_diagnostics(loops, ref, ref_missing, scans, min_separation=30, search_radius_m=5.0)
    assert diag.n_loops_checked == 2


def test_revisits_beyond_the_search_radius_are_counted() -> None:
    ref = square_loop()
    scans = np.arange(len(ref), dtype=np.int64)
    last = len(ref) - 1  # truly back at keyframe 0 (and 1 m from keyframes 1 and 39)
    # the estimate drifted: the last keyframe 7 m from where keyframe 0 was estimated
    drifted = ref.copy()
    drifted[last, :2] += (0.0, 7.0)
    diag = loop_diagnostics([], drifted, ref, scans, min_separation=30, search_radius_m=5.0)
    # keyframes at least 30 older within 1.5 m of the last one in the reference: 0 and 1;
    # keyframe 39 is 1 m from keyframe 0 too but only 39 >= 30 older -> a revisit as well
    assert diag.n_revisits == 2
    assert [(j, s) for j, s, _ in diag.missed_revisits] == [(last, last)]
    assert diag.missed_revisits[0][2] > 5.0
    m = diag.to_metrics()
    assert m["revisits"] == 2 and m["revisits_beyond_search_radius"] == 1
    # without the drift no revisit is beyond the radius
    diag = loop_diagnostics([], ref, ref, scans, min_separation=30, search_radius_m=5.0)
    assert diag.n_revisits == 2 and diag.missed_revisits == []
