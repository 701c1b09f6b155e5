"""The SE(2) helpers' scalar fast paths give the numpy array formulas' results bit for bit."""

from __future__ import annotations

import numpy as np

from adaptive_slam.geometry import se2


def _wrap(theta: object) -> float:
    return float((np.asarray(theta, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi)


def _compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # the array formula of se2.compose before its fast path
    ax, ay, at = np.asarray(a, dtype=float)
    bx, by, bt = np.asarray(b, dtype=float)
    c, s = np.cos(at), np.sin(at)
    return np.array([ax + c * bx - s * by, ay + s * bx + c * by, _wrap(at + bt)])


def _inverse(a: np.ndarray) -> np.ndarray:
    ax, ay, at = np.asarray(a, dtype=float)
    c, s = np.cos(at), np.sin(at)
    return np.array([-c * ax - s * ay, s * ax - c * ay, _wrap(-at)])


def test_compose_inverse_between_equal_the_array_formulas_bit_for_bit() -> None:
    rng = np.random.default_rng(0)
    special = [np.pi, -np.pi, 0.0, -0.0, np.nextafter(np.pi, 0.0), -np.nextafter(np.pi, 0.0)]
    for scale in (1e-9, 1e-3, 1.0, 3.2, 50.0, 1e4):
        for _ in range(2000):
            a, b = rng.normal(size=3) * scale, rng.normal(size=3) * scale
            if rng.random() < 0.1:
                a[2] = rng.choice(special)
            assert se2.compose(a, b).tobytes() == _compose(a, b).tobytes()
            assert se2.inverse(a).tobytes() == _inverse(a).tobytes()
            assert se2.between(a, b).tobytes() == _compose(_inverse(a), b).tobytes()
            p = se2.pose(float(a[0]), float(a[1]), float(a[2]))
            assert p.tobytes() == np.array([a[0], a[1], _wrap(a[2])]).tobytes()
            assert se2.pose(*a).tobytes() == p.tobytes()


def test_pose_helpers_accept_lists_and_ints() -> None:
    assert (
        se2.compose([1, 2, 3], [0.5, 0, -3]).tobytes()
        == _compose(np.array([1.0, 2.0, 3.0]), np.array([0.5, 0.0, -3.0])).tobytes()
    )
    assert se2.between((0, 0, 0), [1, 1, 1]).tolist() == [1.0, 1.0, 1.0]
    assert se2.pose(1, 2, 4).tobytes() == np.array([1.0, 2.0, _wrap(4)]).tobytes()
