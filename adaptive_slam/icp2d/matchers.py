"""The three 2D scan matchers of the AGV paper (Sec. 2.2–2.3) behind one ``register()`` interface.

Notation follows the paper: P is the fixed (target) cloud, Q the moving (source) cloud, and the
estimated pose x = [x, y, θ] maps a source point q into the target frame as h(q) = R(θ)·q + t. The
residual of a correspondence is r = h(q) − p (point-to-point) or r = n·(h(q) − p) (point-to-plane,
a point-to-line distance in 2D, n the target normal). Gauss–Newton solves H·Δx = −g with H = JᵀWJ
and
g = JᵀWr (W = robust-kernel weights, identity by default), as the paper's Δx = −H⁻¹g.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from numpy.linalg import _umath_linalg
from numpy.typing import ArrayLike, NDArray

from adaptive_slam.config_build import NON_NEGATIVE, POSITIVE, UNIT_OPEN_LOW, at_least, domains
from adaptive_slam.errors import RegistrationError
from adaptive_slam.geometry.se2 import pose, transform_points
from adaptive_slam.icp2d.target import TargetCloud, as_target, single_thread

FloatArray = NDArray[np.float64]
Variant = Literal["svd", "gn_p2p", "gn_p2pl"]
VARIANTS: tuple[str, ...] = ("svd", "gn_p2p", "gn_p2pl")
RobustKernel = Literal["none", "huber", "cauchy"]


@domains(
    max_iterations=at_least(1),
    tolerance=NON_NEGATIVE,
    max_correspondence_distance_m=POSITIVE,
    kernel_scale_m=POSITIVE,
    normal_neighbours=at_least(2),
    min_correspondences=at_least(3),
    max_step_m=POSITIVE,
    max_step_rad=POSITIVE,
    degeneracy_ratio=UNIT_OPEN_LOW,
)
@dataclass(frozen=True)
class IcpOptions:
    """Options shared by the three matchers.

    ``tolerance``: convergence when the change of the mean correspondence error between two
    iterations falls below it (the paper: 1e-8 m). ``max_correspondence_distance_m``: pairs farther
    apart are ignored (``None`` = all nearest neighbours, the paper's setting). ``robust_kernel``
    with
    ``kernel_scale_m``: Huber or Cauchy weights on the residuals (off by default, as the paper).
    ``normal_neighbours``: k of the PCA normal fit (point-to-plane only). ``max_step_m`` /
    ``max_step_rad``: a trust region on each Gauss–Newton step (the step is scaled down to fit),
    which
    keeps GN from running away along a weakly constrained direction such as a corridor's axis; off
    (``None``) by default, as the paper. ``degeneracy_ratio``: solution remapping (Zhang, Kaess &
    Singh, ICRA 2016) — a translation direction whose eigenvalue of the translational information
    (the Schur complement of H on x, y) is below this fraction of the largest is not updated, so in
    a straight corridor the along-axis motion stays at the initial guess instead of sliding to
    whichever door frame fits; off by default.
    """

    max_iterations: int = 100
    tolerance: float = 1e-8
    max_correspondence_distance_m: float | None = None
    robust_kernel: RobustKernel = "none"
    kernel_scale_m: float = 0.05
    normal_neighbours: int = 5
    min_correspondences: int = 3
    max_step_m: float | None = None
    max_step_rad: float | None = None
    degeneracy_ratio: float | None = None

    def __post_init__(self) -> None:
        if self.max_iterations < 1:
            raise RegistrationError(f"max_iterations must be >= 1, got {self.max_iterations}")
        if self.robust_kernel not in ("none", "huber", "cauchy"):
            raise RegistrationError(
                f"robust_kernel must be 'none', 'huber' or 'cauchy', got {self.robust_kernel!r}"
            )
        if self.kernel_scale_m <= 0:
            raise RegistrationError(f"kernel_scale_m must be > 0, got {self.kernel_scale_m}")
        if self.min_correspondences < 3:
            raise RegistrationError("min_correspondences must be >= 3")


@dataclass(frozen=True)
class RegistrationResult:
    """Outcome of one registration.

    ``transform``: the SE(2) pose [x, y, θ] (m, rad) of the source frame in the target frame.
    ``iterations``: number of pose updates. ``error_history``: the mean Euclidean correspondence
    distance (m) at the start of each iteration and after the last update. ``final_error`` its last
    value. ``n_correspondences``: pairs used at the end; ``inlier_ratio`` their share of the source
    points. ``converged``: the tolerance was reached (or, for SVD, the error stopped decreasing).
    ``success``: a transform was estimated at all (False with fewer than the minimum number of
    correspondences or a singular system; then ``transform`` is the initial guess). ``hessian``:
    the final 3×3 JᵀWJ (an information matrix up to the noise scale).
    """

    transform: FloatArray
    iterations: int
    final_error: float
    error_history: tuple[float, ...]
    n_correspondences: int
    inlier_ratio: float
    converged: bool
    success: bool
    time_ms: float
    variant: str
    message: str = ""
    hessian: FloatArray = field(default_factory=lambda: np.zeros((3, 3)))
    #: the distances (M,) and indices (M,) of the nearest target point of each source point at
    #: ``transform`` when the last iteration computed them there (``None`` otherwise): what
    #: ``target.nearest(transform_points(transform, source))`` returns, without the query
    final_nearest: tuple[FloatArray, NDArray[np.intp]] | None = field(
        default=None, repr=False, compare=False
    )


def _robust_weights(residual_norm: FloatArray, kernel: str, scale: float) -> FloatArray | None:
    if kernel == "none":
        return None
    if kernel == "huber":
        return np.minimum(1.0, scale / np.maximum(residual_norm, 1e-12))
    return 1.0 / (1.0 + (residual_norm / scale) ** 2)


def _svd_step(q: FloatArray, p: FloatArray, w: FloatArray | None) -> tuple[FloatArray, FloatArray]:
    """Closed-form rigid alignment of matched sets (Kabsch): R = V·Uᵀ from the SVD of the
    cross-covariance of the centred sets, t = p̄ − R·q̄. Returns the increment and JᵀJ-like 3×3."""
    if w is None:
        n = len(q)  # sum / n is what ndarray.mean computes, without its Python-level wrapper
        q_bar, p_bar = np.add.reduce(q, axis=0) / n, np.add.reduce(p, axis=0) / n
        cov = (q - q_bar).T @ (p - p_bar)
    else:
        ws = w / w.sum()
        q_bar, p_bar = ws @ q, ws @ p
        cov = ((q - q_bar) * ws[:, None]).T @ (p - p_bar)
    u, _, vt = np.linalg.svd(cov)
    rot = vt.T @ u.T
    if rot[0, 0] * rot[1, 1] - rot[0, 1] * rot[1, 0] < 0:  # reflection: flip the weakest axis
        vt[-1] *= -1.0
        rot = vt.T @ u.T
    t = p_bar - rot @ q_bar
    theta = math.atan2(rot[1, 0], rot[0, 0])  # in (−π, π]: no wrapping needed
    return np.array([t[0], t[1], theta]), np.zeros((3, 3))


def _gn_p2p_system(
    x: FloatArray, q: FloatArray, p: FloatArray, w: FloatArray | None
) -> tuple[FloatArray, FloatArray]:
    """H = JᵀWJ and g = JᵀWr of the point-to-point residual; J rows [1, 0, a] and [0, 1, b]."""
    return _gn_p2p_moved(transform_points(x, q), x, p, w)


def _gn_p2p_moved(
    moved: FloatArray, x: FloatArray, p: FloatArray, w: FloatArray | None
) -> tuple[FloatArray, FloatArray]:
    # from the moved points h = R q + t: R q = h − t, so a = −(R q)_y and b = (R q)_x
    if w is None:
        # unweighted: every sum from two (N, 2) differences in four reductions —
        # c = R q = [b, −a], d = r; Σ(a² + b²) = Σ|c|², Σ(a r_x + b r_y) = Σ(c_x r_y − c_y r_x)
        c = moved - x[:2]
        d = moved - p
        sc = np.add.reduce(c, axis=0)
        sd = np.add.reduce(d, axis=0)
        cd = c.T @ d
        sw = float(len(moved))
        hess = np.array(
            [[sw, 0.0, -sc[1]], [0.0, sw, sc[0]], [-sc[1], sc[0], np.einsum("ij,ij->", c, c)]]
        )
        return hess, np.array([sd[0], sd[1], cd[0, 1] - cd[1, 0]])
    a = x[1] - moved[:, 1]  # ∂(R q)_x / ∂θ = −q_x sinθ − q_y cosθ
    b = moved[:, 0] - x[0]  # ∂(R q)_y / ∂θ = q_x cosθ − q_y sinθ
    rx = moved[:, 0] - p[:, 0]
    ry = moved[:, 1] - p[:, 1]
    # all weighted sums in one product: columns 1, a, b, a²+b², rx, ry, a·rx + b·ry
    cols = np.stack([np.ones_like(a), a, b, a * a + b * b, rx, ry, a * rx + b * ry])
    sums = cols @ w
    sw, swa, swb, sab, srx, sry, sg = sums
    hess = np.array([[sw, 0.0, swa], [0.0, sw, swb], [swa, swb, sab]])
    return hess, np.array([srx, sry, sg])


def _gn_p2pl_system(
    x: FloatArray, q: FloatArray, p: FloatArray, n: FloatArray, w: FloatArray | None
) -> tuple[FloatArray, FloatArray]:
    """H and g of the point-to-line residual n·(R q + t − p); J = [n_x, n_y, n_x a + n_y b]."""
    return _gn_p2pl_moved(transform_points(x, q), x, p, n, w)


def _gn_p2pl_moved(
    moved: FloatArray,
    x: FloatArray,
    p: FloatArray,
    n: FloatArray,
    w: FloatArray | None,
    d: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    # ``d``: moved − p when the caller has it already
    a = x[1] - moved[:, 1]
    b = moved[:, 0] - x[0]
    if d is None:
        d = moved - p
    n0, n1 = n[:, 0], n[:, 1]
    r = n0 * d[:, 0] + n1 * d[:, 1]
    # the Jacobian rows [n_x, n_y, n_x a + n_y b], filled in place (np.column_stack's values and
    # C layout, so the same products below, at less per-iteration cost)
    jac = np.empty((len(n), 3))
    jac[:, :2] = n
    jac[:, 2] = n0 * a + n1 * b
    jw = jac if w is None else jac * w[:, None]
    return jw.T @ jac, jw.T @ r


def _prepare_source(source: ArrayLike) -> FloatArray:
    src = np.asarray(source, dtype=float)
    if src.ndim != 2 or src.shape[1] != 2:
        raise RegistrationError(f"source must have shape (N, 2), got {src.shape}")
    return src[np.all(np.isfinite(src), axis=1)]


def register(
    source: ArrayLike,
    target: ArrayLike | TargetCloud,
    initial: ArrayLike | None = None,
    *,
    variant: str = "gn_p2pl",
    options: IcpOptions | None = None,
    **overrides: object,
) -> RegistrationResult:
    """Align ``source`` (N, 2) to ``target`` (M, 2, or a prepared :class:`TargetCloud`).

    ``initial`` is the starting pose [x, y, θ] of the source frame in the target frame (identity
    when
    omitted). ``variant`` picks the matcher: ``svd`` (classical point-to-point ICP, closed-form SVD
    rotation, keeps the last valid transform when the error increases), ``gn_p2p`` (Gauss–Newton
    point-to-point) or ``gn_p2pl`` (Gauss–Newton point-to-plane). ``overrides`` replace fields of
    ``options`` (e.g. ``max_correspondence_distance_m=0.5``). Non-finite source points are dropped.
    Fewer than ``min_correspondences`` pairs gives a result with ``success=False``, never an
    exception.
    """
    if variant not in VARIANTS:
        raise RegistrationError(f"unknown variant {variant!r}; choose one of {', '.join(VARIANTS)}")
    opts = options or IcpOptions()
    if overrides:
        try:
            opts = replace(opts, **overrides)  # type: ignore[arg-type]
        except TypeError as exc:
            raise RegistrationError(f"unknown ICP option: {exc}") from None
    start = time.perf_counter()
    x0 = np.zeros(3) if initial is None else np.asarray(initial, dtype=float).reshape(3).copy()
    src = _prepare_source(source)
    tgt = as_target(target, normal_neighbours=opts.normal_neighbours)
    with single_thread():
        normals = tgt.normals if variant == "gn_p2pl" else None
        result = _iterate(src, tgt, normals, x0, variant, opts, start)
    if result.final_nearest is not None and len(src) != np.shape(source)[0]:
        # non-finite source points were dropped: the query is not one per source point
        result = replace(result, final_nearest=None)
    return result


def _iterate(
    src: FloatArray,
    tgt: TargetCloud,
    normals: FloatArray | None,
    x: FloatArray,
    variant: str,
    opts: IcpOptions,
    start: float,
) -> RegistrationResult:
    history: list[float] = []
    hess = np.zeros((3, 3))
    n_corr, converged, message = 0, False, ""
    iterations = 0
    x_prev = x.copy()
    max_d = opts.max_correspondence_distance_m

    def finish(
        pose_: FloatArray,
        success: bool,
        msg: str,
        nearest: tuple[FloatArray, NDArray[np.intp]] | None = None,
    ) -> RegistrationResult:
        transform = pose(*pose_)
        if nearest is not None and transform.tobytes() != pose_.tobytes():
            nearest = None  # re-wrapping moved the angle by a rounding: the query is not its
        return RegistrationResult(
            transform=transform,
            iterations=iterations,
            final_error=history[-1] if history else float("nan"),
            error_history=tuple(history),
            n_correspondences=n_corr,
            inlier_ratio=n_corr / len(src) if len(src) else 0.0,
            converged=converged,
            success=success,
            time_ms=1e3 * (time.perf_counter() - start),
            variant=variant,
            message=msg,
            hessian=hess,
            final_nearest=nearest,
        )

    x_initial = x.copy()
    best_err, best_x, stall = float("inf"), x.copy(), 0
    # per-iteration overhead matters here (an iteration is ~0.1 ms on a 360-beam scan): the
    # source columns are split once, and the KD-tree is queried without the wrapper's copies
    src_x, src_y = src[:, 0].copy(), src[:, 1].copy()
    n_src = len(src)
    from adaptive_slam.icp2d import _icp_kernels  # numba, on the first registration

    for _ in range(opts.max_iterations + 1):
        # _transform(x, src_x, src_y) in one compiled pass (the same arithmetic)
        moved = _icp_kernels.transform(
            float(np.cos(x[2])), float(np.sin(x[2])), float(x[0]), float(x[1]), src_x, src_y
        )
        dist, idx = tgt.nearest_unchecked(moved)
        if max_d is None:  # an unbounded nearest-neighbour query matches every point
            mask, n_corr = None, n_src if len(tgt) else 0
        else:
            mask = dist <= max_d
            n_corr = int(np.count_nonzero(mask))
        every = n_corr == n_src  # skip the fancy indexing when every pair counts
        if n_corr < opts.min_correspondences:
            message = f"{n_corr} correspondences (< {opts.min_correspondences})"
            if history:  # keep the last transform that had enough support
                return finish(x_prev, True, message)
            return finish(x_initial, False, message)
        # (ndarray.mean is add.reduce over the count, without its Python-level wrapper)
        err = float(np.add.reduce(dist) / n_src if every else np.add.reduce(dist[mask]) / n_corr)
        if variant == "svd" and history and err > history[-1]:
            converged, message = True, "error increased; kept the last valid transform"
            return finish(x_prev, True, message)
        history.append(err)
        if len(history) > 1 and abs(history[-2] - history[-1]) < opts.tolerance:
            converged = True
            break
        if err < best_err - opts.tolerance:
            best_err, best_x, stall = err, x.copy(), 0
        else:
            stall += 1
            if stall >= _STALL_ITERATIONS:
                # nearest-neighbour correspondences can flip back and forth (a 2-cycle whose error
                # change stays above the tolerance): stop at the best pose seen
                converged, message = True, "error stopped decreasing; kept the best transform"
                history.append(best_err)
                return finish(best_x, True, message)
        if iterations >= opts.max_iterations:
            message = "maximum iterations reached"
            break
        matched = idx if every else idx[mask]
        p = tgt.points[matched]
        x_prev = x.copy()
        m = moved if every else moved[mask]  # the matched source points, already moved by x
        step: tuple[FloatArray, FloatArray] | None
        if variant == "svd":
            step = _svd_update(x, m, p, opts)
        elif variant == "gn_p2p":
            step = _gn_p2p_update(x, m, p, opts)
        else:
            assert normals is not None
            step = _gn_p2pl_update(x, m, p, normals[matched], opts)
        if step is None:
            message = "singular normal equations"
            return finish(x_prev, iterations > 0, message)
        x, hess = step
        iterations += 1
    # the loop ends by a break: dist and idx are the query at x
    return finish(x, True, message, (np.asarray(dist, dtype=np.float64), idx.astype(np.intp)))


_STALL_ITERATIONS = 3


def _transform(x: FloatArray, src_x: FloatArray, src_y: FloatArray) -> FloatArray:
    """``transform_points(x, src)`` from the source's split columns (the same arithmetic)."""
    c, s = np.cos(x[2]), np.sin(x[2])
    out = np.empty((len(src_x), 2))
    out[:, 0] = c * src_x - s * src_y + x[0]
    out[:, 1] = s * src_x + c * src_y + x[1]
    return out


def _svd_update(
    x: FloatArray, moved: FloatArray, p: FloatArray, opts: IcpOptions
) -> tuple[FloatArray, FloatArray]:
    """One classical ICP step from the source points already moved by x: the closed-form
    alignment of the matched sets, composed onto x."""
    w = None
    if opts.robust_kernel != "none":
        res = np.linalg.norm(moved - p, axis=1)
        w = _robust_weights(res, opts.robust_kernel, opts.kernel_scale_m)
    delta, hess = _svd_step(moved, p, w)
    # compose(delta, x) on Python floats (a few microseconds less per iteration)
    c, s = math.cos(delta[2]), math.sin(delta[2])
    x0, x1 = float(x[0]), float(x[1])
    theta = (float(delta[2]) + float(x[2]) + math.pi) % (2.0 * math.pi) - math.pi
    return np.array([delta[0] + c * x0 - s * x1, delta[1] + s * x0 + c * x1, theta]), hess


def _solve(hess: FloatArray, grad: FloatArray, opts: IcpOptions) -> FloatArray | None:
    # a cheap singularity test (np.linalg.cond costs an SVD per iteration): det(H) relative to the
    # cube of its scale. The trace in np.trace's order; det and solve by the LAPACK gufuncs that
    # np.linalg.det / np.linalg.solve call (the same results, without their per-call checks, a
    # third of an iteration's time on a 180-point scan)
    scale = float(hess[0, 0]) + float(hess[1, 1]) + float(hess[2, 2])
    if not math.isfinite(scale) or scale <= 0:
        return None
    det = float(_umath_linalg.det(hess, signature="d->d"))
    if abs(det) < 1e-12 * scale**3:
        if opts.degeneracy_ratio is None:
            return None
        # degeneracy-aware: the minimum-norm step moves nothing along the null directions
        return np.asarray(-np.linalg.pinv(hess, rcond=1e-9) @ grad)
    if not math.isfinite(det):  # a non-finite H: np.linalg.solve's own handling (it raises)
        return np.asarray(-np.linalg.solve(hess, grad))
    # a finite det(H) ≠ 0: the LU of the solve has no zero pivot, nothing for its checks to catch
    return np.asarray(-_umath_linalg.solve1(hess, grad, signature="dd->d"))


def _remap_degenerate(delta: FloatArray, hess: FloatArray, ratio: float) -> FloatArray:
    # translational information with the rotation marginalised out (Schur complement)
    h_tt = hess[:2, :2] - np.outer(hess[:2, 2], hess[2, :2]) / max(hess[2, 2], 1e-12)
    evals, evecs = np.linalg.eigh(h_tt)
    if evals[0] >= ratio * evals[1]:
        return delta
    strong = evecs[:, 1]
    out = delta.copy()
    out[:2] = strong * float(strong @ delta[:2])
    return out


def _limit_step(delta: FloatArray, opts: IcpOptions) -> FloatArray:
    scale = 1.0
    if opts.max_step_m is not None:
        scale = min(scale, opts.max_step_m / max(float(np.hypot(delta[0], delta[1])), 1e-12))
    if opts.max_step_rad is not None:
        scale = min(scale, opts.max_step_rad / max(abs(float(delta[2])), 1e-12))
    return delta * scale


def _gn_update(
    x: FloatArray, hess: FloatArray, grad: FloatArray, opts: IcpOptions
) -> tuple[FloatArray, FloatArray] | None:
    """x + Δx with Δx = −H⁻¹g, remapped off degenerate directions and limited to the trust region
    when those options are on; ``None`` on a singular system."""
    delta = _solve(hess, grad, opts)
    if delta is None:
        return None
    if opts.degeneracy_ratio is not None:
        delta = _remap_degenerate(delta, hess, opts.degeneracy_ratio)
    if opts.max_step_m is not None or opts.max_step_rad is not None:
        delta = _limit_step(delta, opts)
    new = x + delta
    # wrap_angle's arithmetic on a Python float (the same remainder, without array overhead)
    new[2] = (float(new[2]) + math.pi) % (2.0 * math.pi) - math.pi
    return new, hess


def _gn_p2p_update(
    x: FloatArray, moved: FloatArray, p: FloatArray, opts: IcpOptions
) -> tuple[FloatArray, FloatArray] | None:
    w = None
    if opts.robust_kernel != "none":
        w = _robust_weights(
            np.linalg.norm(moved - p, axis=1), opts.robust_kernel, opts.kernel_scale_m
        )
    hess, grad = _gn_p2p_moved(moved, x, p, w)
    if opts.degeneracy_ratio is None and opts.max_step_m is None and opts.max_step_rad is None:
        return _gn_p2p_closed_form(x, hess, grad)
    return _gn_update(x, hess, grad, opts)


def _gn_p2p_closed_form(
    x: FloatArray, hess: FloatArray, grad: FloatArray
) -> tuple[FloatArray, FloatArray] | None:
    """x + Δx, Δx = −H⁻¹g, for the point-to-point normal matrix, whose structure
    ``[[W, 0, A], [0, W, B], [A, B, S]]`` gives the solution in closed form (Schur complement
    on θ), an order of magnitude cheaper than the general 3×3 solve of an inner loop; ``None``
    when singular, by the same det(H) test as ``_solve`` (det H = W²·(S − (A² + B²)/W))."""
    w_, a_, b_, s_ = float(hess[0, 0]), float(hess[0, 2]), float(hess[1, 2]), float(hess[2, 2])
    g0, g1, g2 = float(grad[0]), float(grad[1]), float(grad[2])
    scale = 2.0 * w_ + s_
    if not math.isfinite(scale) or scale <= 0.0 or w_ <= 0.0:
        return None
    schur = s_ - (a_ * a_ + b_ * b_) / w_
    if abs(w_ * w_ * schur) < 1e-12 * scale**3:
        return None
    d_theta = (-g2 + (a_ * g0 + b_ * g1) / w_) / schur
    theta = (float(x[2]) + d_theta + math.pi) % (2.0 * math.pi) - math.pi
    new = np.array(
        [float(x[0]) + (-g0 - a_ * d_theta) / w_, float(x[1]) + (-g1 - b_ * d_theta) / w_, theta]
    )
    return new, hess


def _gn_p2pl_update(
    x: FloatArray, moved: FloatArray, p: FloatArray, n: FloatArray, opts: IcpOptions
) -> tuple[FloatArray, FloatArray] | None:
    w = None
    d = moved - p
    if opts.robust_kernel != "none":
        res = np.abs(np.einsum("ij,ij->i", d, n))
        if opts.robust_kernel == "huber":
            # the weights, the Jacobian and the residuals of _gn_p2pl_moved in one compiled
            # pass (the same values), then its two products
            from adaptive_slam.icp2d import _icp_kernels

            jac, jw, r = _icp_kernels.p2pl_huber_rows(
                moved, d, n, res, float(opts.kernel_scale_m), float(x[0]), float(x[1])
            )
            return _gn_update(x, jw.T @ jac, jw.T @ r, opts)
        w = _robust_weights(res, opts.robust_kernel, opts.kernel_scale_m)
    return _gn_update(x, *_gn_p2pl_moved(moved, x, p, n, w, d), opts)
