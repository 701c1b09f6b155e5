"""The racing paper's constrainability score (Sec. II-A), reduced to 2D scan matching.

A 2D registration estimates ξ = [θ, x, y] (rotation first, as the paper orders ξ = [θᵀ tᵀ]ᵀ). At
θ = 0 a point-to-line correspondence (p, n) — p the source point in the sensor frame, n the unit
normal of its target line rotated into the sensor frame — has the Jacobian

    J^p2pl = [p × n, n_x, n_y],        p × n = p_x n_y − p_y n_x = n_x (−p_y) + n_y p_x,

and a point-to-point correspondence p the two rows J^p2p = [[−p_y, 1, 0], [p_x, 0, 1]]. The normal
matrix is H = Σ J^p2plᵀ J^p2pl + Σ J^p2pᵀ J^p2p (the paper's eq. 1) and its diagonal the paper's
C^tot = C^p2pl + C^p2p:

    C^θ = Σ (p × n)² + Σ (p_x² + p_y²),     C^t = Σ [n_x², n_y²] + Σ [1, 1].

The score normalises each block by its ∞-norm (eq. 3): c = [C^θ / |C^θ|, C^t / ‖C^t‖∞] ∈ [0, 1]³.
In 3D the rotation block has three entries and its normalisation says which rotation axis is weak;
in 2D it has a single entry, so the paper-exact c^θ is 1 whenever any correspondence constrains the
rotation (and 0 when none does) — the information of the 2D score lies in the translation pair,
e.g. c = [1, ≈0, 1] in a straight corridor along x. ``rotation_length_m`` (off by default) gives
c^θ content: c^θ = C^θ / (C^θ + ‖C^t‖∞ · L²), the rotation information relative to the strongest
translation information at lever arm L (0.5 when a rotation by δ moves the points as much, in the
least-squares sense, as a translation by L·δ along the best-constrained axis).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from adaptive_slam.errors import ConfigError

FloatArray = NDArray[np.float64]


def _points(value: ArrayLike | None, name: str) -> FloatArray:
    if value is None:
        return np.zeros((0, 2))
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ConfigError(f"{name} must have shape (N, 2), got {arr.shape}")
    return arr


def normal_matrix_2d(
    p2pl_points: ArrayLike | None = None,
    normals: ArrayLike | None = None,
    p2p_points: ArrayLike | None = None,
) -> FloatArray:
    """The normal matrix H = JᵀJ (3, 3) at θ = 0, ordered [θ, x, y], of point-to-line pairs
    (``p2pl_points`` (N, 2) in metres with unit ``normals`` (N, 2), both in the sensor frame) plus
    point-to-point pairs (``p2p_points`` (M, 2)); either set may be omitted. Its diagonal is the
    paper's C^tot; units m² (θθ), m (θt) and 1 (tt)."""
    p = _points(p2pl_points, "p2pl_points")
    n = _points(normals, "normals") if normals is not None else np.zeros((0, 2))
    if len(p) != len(n):
        raise ConfigError(f"{len(p)} p2pl_points but {len(n)} normals")
    q = _points(p2p_points, "p2p_points")
    # J^p2pl rows: [p × n, n_x, n_y]
    jac = np.column_stack([p[:, 0] * n[:, 1] - p[:, 1] * n[:, 0], n[:, 0], n[:, 1]])
    hess = jac.T @ jac
    if len(q):
        # Σ J^p2pᵀ J^p2p with rows [−p_y, 1, 0] and [p_x, 0, 1], summed in closed form
        sx, sy = q.sum(axis=0)
        hess = hess + np.array(
            [
                [float(np.sum(q * q)), -sy, sx],
                [-sy, float(len(q)), 0.0],
                [sx, 0.0, float(len(q))],
            ]
        )
    return np.asarray(hess, dtype=float)


def normalise_constrainability(
    c_tot: ArrayLike, rotation_length_m: float | None = None
) -> FloatArray:
    """The score c (3,) in [0, 1] from C^tot = [C^θ, C^x, C^y] (the diagonal of H): the paper's
    block-wise ∞-norm normalisation (eq. 3), a zero block giving zeros; with ``rotation_length_m``
    L, c^θ = C^θ / (C^θ + ‖C^t‖∞ · L²) instead (see the module docstring)."""
    c = np.asarray(c_tot, dtype=float).reshape(3)
    if rotation_length_m is not None and not rotation_length_m > 0:
        raise ConfigError(f"rotation_length_m must be > 0, got {rotation_length_m}")
    out = np.zeros(3)
    t_max = float(np.max(np.abs(c[1:])))
    if t_max > 0:
        out[1:] = np.abs(c[1:]) / t_max  # c^t = C^t / ‖C^t‖∞
    c_theta = abs(float(c[0]))
    if rotation_length_m is None:
        out[0] = 1.0 if c_theta > 0 else 0.0  # c^θ = C^θ / |C^θ|: a 1-d block
    elif c_theta > 0:
        out[0] = c_theta / (c_theta + t_max * rotation_length_m**2)
    return out


def constrainability_score(
    p2pl_points: ArrayLike | None = None,
    normals: ArrayLike | None = None,
    p2p_points: ArrayLike | None = None,
    *,
    rotation_length_m: float | None = None,
) -> FloatArray:
    """The constrainability score c (3,) = [c^θ, c^x, c^y] in [0, 1] of point-to-line pairs
    (points (N, 2) and unit normals (N, 2) in the sensor frame, metres) and point-to-point pairs
    (M, 2); low entries mark weakly constrained directions. Paper-exact by default; see
    :func:`normalise_constrainability` for ``rotation_length_m``."""
    hess = normal_matrix_2d(p2pl_points, normals, p2p_points)
    return normalise_constrainability(np.diag(hess), rotation_length_m)


def normal_matrix_eigenvalues(hess: ArrayLike) -> FloatArray:
    """Ascending eigenvalues (k,) of a symmetric normal matrix H (k, k) — the raw context of the
    paper's eigenvalue baseline; not invariant to the frame origin (the θ rows carry metres)."""
    return np.asarray(np.linalg.eigvalsh(np.asarray(hess, dtype=float)), dtype=float)


def constrainability_and_eigenvalues(
    p2pl_points: ArrayLike | None = None,
    normals: ArrayLike | None = None,
    p2p_points: ArrayLike | None = None,
    *,
    rotation_length_m: float | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Both stats a 2D pipeline reports from one normal matrix: the score c (3,) and the ascending
    eigenvalues (3,) of H (inputs as :func:`normal_matrix_2d`)."""
    hess = normal_matrix_2d(p2pl_points, normals, p2p_points)
    score = normalise_constrainability(np.diag(hess), rotation_length_m)
    return score, normal_matrix_eigenvalues(hess)
