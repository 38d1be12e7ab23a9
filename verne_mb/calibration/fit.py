"""Identification: the deviations and the tracker frame that explain the measured target positions.

Gauss-Newton (damped only when a full step does not lower the sum of
squares) on the exact multibody model. Unknowns: the 48
deviations ``theta`` (:data:`~verne_mb.calibration.measurement.PARAMETERS`,
mm and deg) and, with positions in the tracker frame, the frame's six
(:data:`~verne_mb.calibration.measurement.FRAME_PARAMETERS`). Each iteration
builds the machine once (:func:`verne_mb.kinematics.closure.build`), solves
every pose warm-started from the last accepted configurations, and takes the
Jacobian analytically from the sensitivity analysis
(:func:`verne_mb.calibration.measurement.jacobian`), no finite differences.
BLAS runs on one thread (:func:`~verne_mb.calibration.measurement.one_blas_thread`).

Rank decision: the Jacobian's columns are scaled to unit norm and its
singular values below :data:`RANK_TOL` times the largest are the
unidentifiable directions (the tracker frame absorbs the machine's global
position and orientation; with every target at P the platform's orientation
is not seen at all). The rank is first that of the ideal machine at the
measured poses (:func:`structural_rank`): its symmetry makes the rods'
shifts along x exactly null, and a deviated machine only weakly sees them
(singular values 1e-6 to 1e-5 of the largest). Of those directions, largest
first, the noise keeps the ones before the first whose predicted 1-sigma
uncertainty exceeds :data:`STD_BOUND_MM` (:func:`noise_rank`): iterating a
direction the noise cannot pin drifts the estimate to millimetres, against
the model file's plausibility bound. Gauss-Newton runs on as many base
parameters (a pivoted QR), the others held at the input model's values;
then, when the residual shows less noise than stated, on the wider set that
noise pins (the weakly visible directions too) for at most
:data:`WEAK_ITER` steps, kept only when it converges (noise-free data pin
them in two or three). Along the exactly null directions the estimate is
the least-norm one: the deviations' change from the input model, in
:data:`PARAMETER_SCALE` units (mm, and for a guideway tilt the mm it moves a
slider over 1000 mm), is the smallest that fits (the frame is not counted);
the move there is null to first order, so the base parameters are polished
after it.

Statistics (``calibration.json``): the noise estimate ``sqrt(SSR / (3 n -
rank))``, chi-square with the stated sigma, the parameters' covariance
``sigma^2 (J^T J)^+`` projected as the least-norm rule projects the
estimate, the observability indices O1 to O5 of the column-scaled Jacobian,
and the predicted accuracy of the targets over the feasible workspace.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.linalg
import scipy.stats

from verne_mb.calibration import data, measurement
from verne_mb.calibration.measurement import FRAME_PARAMETERS, PARAMETER_UNITS, PARAMETERS, Frame
from verne_mb.exceptions import InputError, VerneError
from verne_mb.model import params
from verne_mb.model import tolerances as tl

#: Singular values of the column-scaled Jacobian below this fraction of the largest are unidentifiable directions.
RANK_TOL = 1e-7
#: A direction of the column-scaled Jacobian whose predicted 1-sigma uncertainty, given the noise and measured in
#: the least-norm rule's units (:data:`PARAMETER_SCALE`, the frame not counted), exceeds this is unidentifiable
#: (mm): a third of the model file's plausibility bound on a deviation, so that the estimate's 3-sigma range stays
#: inside the plausible one (iterating such directions drifts the estimate against the bound).
STD_BOUND_MM = params.MAX_DEVIATION_MM / 3.0
#: Gauss-Newton stops (converged) when a step moves every predicted coordinate by less than this, mm.
STEP_TOL_MM = 1e-8
#: ... or when an accepted step lowers the sum of squares by less than this fraction of it.
COST_RTOL = 1e-9
#: ... or when an accepted step lowers chi-square (SSR / sigma^2) by less than this: no statistic would change.
CHI2_TOL = 1e-3
#: ... or when the residual is this close to orthogonal to the identifiable directions (cosine).
GRADIENT_RTOL = 1e-6
MAX_ITER = 60
#: Gauss-Newton steps allowed to identify the directions that are null on the ideal machine but weakly visible on
#: the deviated one (:func:`structural_rank`): noise-free data pin them in two or three, 10 um noise never does.
WEAK_ITER = 8
#: The least-norm rule's unit of each parameter: 1 mm, and for a guideway tilt the degree that moves a slider
#: by 1 mm over a 1000 mm stroke (1 deg counts as 17.45 mm).
PARAMETER_SCALE = np.array([1000.0 * math.pi / 180.0 if u == "deg" else 1.0 for u in PARAMETER_UNITS])
#: A row is an outlier when a coordinate of its residual exceeds this many sigma.
OUTLIER_SIGMA = 5.0
#: At most this fraction of the rows is set aside as outliers (the worst first), in one refit.
OUTLIER_FRACTION = 0.1
#: A model is adequate when the chi-square p-value is at least this.
ADEQUATE_P = 0.01
#: Random stroke triples drawn for the predicted accuracy over the feasible workspace (the feasible ones are kept).
WORKSPACE_DRAWS = 1500
POSITIONS_IN = ("tracker", "machine")


@dataclass(frozen=True)
class _State:
    """One point of the iteration: deviations, frame, the machine's poses and the residuals."""

    theta: np.ndarray
    frame: Frame
    machine: object
    solved: measurement.Solved
    predicted: np.ndarray  # (N, 3) tracker frame
    residual: np.ndarray  # (N, 3) measured - predicted

    @property
    def ssr(self) -> float:
        return float((self.residual**2).sum())


@dataclass(frozen=True)
class Calibration:
    """The result of a fit (what ``calibration.json`` holds, and what the page and the model file need).

    Attributes:
        status: ``converged`` or ``not_converged``.
        theta: the identified deviations (48,), mm and deg.
        frame: the identified tracker frame.
        report: the ``calibration.json`` object.
        base: the input model.
        machine: the identified machine.
        rows: the rows used (outliers excluded).
        workspace: the feasible workspace points (K, 3) of the predicted accuracy (P, mm) and the predicted
            error there (K,), mm (largest over the targets).
        residual_before: per row and axis (N, 3), nominal model with its best frame, mm.
        residual_after: per row and axis (N, 3), identified model, mm.
        iterations: Gauss-Newton iterations taken (the refit after outliers included).
        positions_in: ``tracker`` (the frame identified too) or ``machine``.
    """

    status: str
    theta: np.ndarray
    frame: Frame
    report: dict
    base: params.Params
    machine: object
    rows: data.Rows
    workspace: tuple[np.ndarray, np.ndarray] = field(default_factory=lambda: (np.zeros((0, 3)), np.zeros(0)))
    residual_before: np.ndarray | None = None
    residual_after: np.ndarray | None = None
    iterations: int = 0
    positions_in: str = "tracker"

    @property
    def converged(self) -> bool:
        """The iteration converged."""
        return self.status == "converged"


def _evaluate(base, theta, frame, rows, poses, index, Q0, machine=None) -> _State | None:
    machine = machine if machine is not None else measurement.try_build(base, theta)
    if machine is None:
        return None
    solved = measurement.solve_poses(machine, poses, Q0)
    if not solved.ok.all():
        return None
    p = measurement.positions(solved, index, rows.target_mm)
    y = frame.apply(p)
    return _State(np.array(theta, dtype=float), frame, machine, solved, y, rows.position_mm - y)


def full_jacobian(state: _State, rows: data.Rows, index, with_frame: bool) -> np.ndarray:
    """D (predicted tracker position) / d (deviations, frame) (3 N, 48 or 54)."""
    Jm = measurement.jacobian(state.machine, state.solved, index, rows.target_mm)
    Jm = np.einsum("ij,njp->nip", state.frame.R, Jm)
    if with_frame:
        Jf = measurement.frame_jacobian(state.frame, state.predicted)
        Jm = np.concatenate([Jm, Jf], axis=2)
    return Jm.reshape(3 * len(rows), -1)


@dataclass(frozen=True)
class Decomposition:
    """The column-scaled Jacobian's SVD and what the rank decision makes of it.

    Attributes:
        D: the column scales (n,) (each column's norm; 1 for a zero column).
        s: singular values (min(3N, n),) of J D^-1, largest first.
        V: right singular vectors (n, n), scaled coordinates.
        U: left singular vectors (3N, k).
        rank: singular values above ``RANK_TOL * s[0]``.
    """

    D: np.ndarray
    s: np.ndarray
    V: np.ndarray
    U: np.ndarray
    rank: int

    @property
    def null(self) -> np.ndarray:
        """The unidentifiable directions (n, n - rank), in the parameters' own units."""
        return self.V[:, self.rank :] / self.D[:, None]

    @property
    def null_scaled(self) -> np.ndarray:
        """The unidentifiable directions (n, n - rank), scaled coordinates, orthonormal."""
        return self.V[:, self.rank :]


def decompose(J: np.ndarray, rank: int | None = None) -> Decomposition:
    """The SVD of the column-scaled ``J`` (3N, n) and its rank (:data:`RANK_TOL`, or ``rank`` when given, >= 0)."""
    D = np.linalg.norm(J, axis=0)
    D = np.where(D > 0, D, 1.0)
    U, s, Vt = np.linalg.svd(J / D, full_matrices=J.shape[0] < J.shape[1])  # V square: the null space too
    if rank is None or rank < 0:
        rank = int((s > RANK_TOL * s[0]).sum()) if len(s) and s[0] > 0 else 0
    return Decomposition(D, s, Vt.T, U[:, : len(s)], rank)


def observability(s: np.ndarray, rows: int) -> dict:
    """The observability indices O1 to O5 of singular values ``s`` (the identifiable ones) of ``rows`` equations.

    O1 = (s_1 ... s_r)^(1/r) / sqrt(rows) (Borm and Menq), O2 = s_min / s_max
    (the inverse condition number, Driels and Pathre), O3 = s_min (Nahvi and
    Hollerbach), O4 = s_min^2 / s_max (noise amplification), O5 = 1 / sum(1 / s_i).
    """
    s = np.asarray(s, dtype=float)
    return {
        "O1": float(np.exp(np.log(s).mean()) / math.sqrt(rows)),
        "O2": float(s[-1] / s[0]),
        "O3": float(s[-1]),
        "O4": float(s[-1] ** 2 / s[0]),
        "O5": float(1.0 / (1.0 / s).sum()),
    }


def _least_norm_weights(n: int) -> np.ndarray:
    w = np.zeros(n)
    w[: len(PARAMETERS)] = 1.0 / PARAMETER_SCALE
    return w


def _least_norm_shift(dec: Decomposition, x_minus_x0: np.ndarray) -> np.ndarray:
    """The move along the unidentifiable directions that makes ``x - x0`` least-norm (weights of the rule)."""
    N = dec.null
    if not N.shape[1]:
        return np.zeros_like(x_minus_x0)
    w = _least_norm_weights(len(x_minus_x0))
    c, *_ = np.linalg.lstsq(w[:, None] * N, -(w * x_minus_x0), rcond=None)
    return N @ c


def _check_inputs(base: params.Params, rows: data.Rows, positions_in: str, sigma_mm: float) -> None:
    if positions_in not in POSITIONS_IN:
        raise InputError(
            f"expected one of {', '.join(POSITIONS_IN)}, got {positions_in!r}", "positions_in", positions_in
        )
    if not (math.isfinite(sigma_mm) and sigma_mm > 0):
        raise InputError(f"expected a positive noise sigma in mm, got {sigma_mm!r}", "sigma_mm", sigma_mm)
    if rows.position_mm is None:
        raise InputError("the rows hold no measured positions", "measurements")
    data.check_strokes(rows, base.rho_min, base.rho_max, "measurements")


def _unassembled_error(rows: data.Rows, poses, index, solved, what: str) -> InputError:
    bad = measurement.assembly_failures(solved)[0]
    row = int(np.flatnonzero(index == bad)[0]) + 1
    return InputError(
        f"{rows.source or '<rows>'}: row {row}, columns {','.join(data.STROKE_COLUMNS)}: {what} does not assemble at "
        f"rho = {', '.join(f'{r:g}' for r in poses[bad])} mm ({solved.status[bad]})",
        parameter="measurements",
        value=[float(r) for r in poses[bad]],
    )


def direction_std(dec: Decomposition, sigma_mm: float) -> np.ndarray:
    """The predicted 1-sigma uncertainty (mm, least-norm rule's units) along each singular direction of ``dec``.

    Along the right singular vector ``v_i`` (scaled coordinates) the
    estimate's coefficient has the standard deviation ``sigma / s_i``; the
    parameters move by ``v_i / D`` per unit coefficient, measured as the
    least-norm rule measures them (mm, a guideway tilt as the mm it moves a
    slider over 1000 mm, the frame not counted). Zero singular values give inf.
    """
    w = _least_norm_weights(len(dec.D))
    size = np.linalg.norm(w[:, None] * dec.V[:, : len(dec.s)] / dec.D[:, None], axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(dec.s > 0, sigma_mm * size / np.where(dec.s > 0, dec.s, 1.0), np.inf)


def noise_rank(dec: Decomposition, sigma_mm: float) -> int:
    """How many leading directions of ``dec`` (at most its rank) come before one whose std exceeds the bound."""
    std = direction_std(dec, sigma_mm)[: dec.rank]
    over = np.flatnonzero(std > STD_BOUND_MM)
    return int(over[0]) if len(over) else dec.rank


def _base_columns(dec: Decomposition, J: np.ndarray) -> np.ndarray:
    """The ``rank`` columns of ``J`` a pivoted QR of the column-scaled ``J`` picks first (sorted)."""
    _, _, piv = scipy.linalg.qr(J / dec.D, pivoting=True, mode="economic")
    return np.sort(piv[: dec.rank])


def _gauss_newton(base, rows, start: _State, cols: np.ndarray, with_frame: bool, max_iter: int, sigma_mm: float):
    """Gauss-Newton on the columns ``cols`` (the others held), damped only when a full step does not lower the SSR.

    Returns:
        (state, converged, iterations).
    """
    poses, index = rows.poses()
    n = len(PARAMETERS) + (6 if with_frame else 0)
    state = start
    lam = 0.0
    for it in range(1, max_iter + 1):
        J = full_jacobian(state, rows, index, with_frame)[:, cols]
        D = np.linalg.norm(J, axis=0)
        D = np.where(D > 0, D, 1.0)
        U, s, Vt = np.linalg.svd(J / D, full_matrices=False)
        r = state.residual.reshape(-1)
        g = U.T @ r
        if float(np.abs(U @ g).max()) < STEP_TOL_MM or np.linalg.norm(g) <= GRADIENT_RTOL * np.linalg.norm(r):
            return state, True, it  # stationary: the residual is orthogonal to every identifiable direction
        new = None
        while lam < 1e12:
            dz = Vt.T @ (s / (s**2 + lam * s[0] ** 2) * g)
            step = np.zeros(n)
            step[cols] = dz / D
            frame = state.frame.updated(step[48:]) if with_frame else state.frame
            new = _evaluate(base, state.theta + step[:48], frame, rows, poses, index, state.solved.Q)
            if new is not None and new.ssr <= state.ssr * (1 + 1e-14) + 1e-30:
                break
            new = None
            lam = max(lam * 10.0, 1e-8)
        if new is None:
            return state, False, it
        moved = float(np.abs(J @ step[cols]).max())
        gain = state.ssr - new.ssr
        state = new
        lam = lam / 10.0 if lam > 1e-7 else 0.0
        if moved < STEP_TOL_MM or gain <= max(COST_RTOL * state.ssr, CHI2_TOL * sigma_mm**2):
            return state, True, it
    return state, False, max_iter


def structural_rank(base, rows: data.Rows, frame: Frame, with_frame: bool, ideal: _State | None = None) -> int:
    """The rank (:data:`RANK_TOL`) of the column-scaled Jacobian of the ideal machine at these poses and targets.

    The ideal machine (no deviations) is symmetric: some combinations (the
    rods moved along x as a whole) are exactly null there. A deviated
    machine breaks the symmetry a little, so they become weakly visible
    (singular values about 1e-5 of the largest at ten times the tolerances,
    mostly through second-order terms); counting them would make the rank
    depend on the machine and the fit crawl along them. They are left to the
    least-norm rule: ``ideal`` is the ideal machine's state when the caller
    has it (None: solved here).
    """
    poses, index = rows.poses()
    if ideal is None:
        ideal = _evaluate(base, np.zeros(len(PARAMETERS)), frame, rows, poses, index, None)
    if ideal is None:  # the ideal machine does not assemble at these poses: the input model's own rank
        return -1
    return decompose(full_jacobian(ideal, rows, index, with_frame)).rank


def _iterate(base, rows, theta0, start: _State, with_frame: bool, max_iter: int, sigma_mm: float):
    """The fit from ``start``: Gauss-Newton on the base parameters, then the least-norm rule.

    Returns:
        (state, converged, iterations, rank).

    The base parameters (a pivoted QR of the column-scaled Jacobian at the
    start, as many as the ideal machine's rank, :func:`structural_rank`, leaves
    and the stated noise pins, :func:`noise_rank`) are iterated, the others
    held, so that no step wanders along the unidentifiable directions. At
    convergence the estimate is moved along the directions null there (to
    first order) to the least-norm one, and Gauss-Newton polishes the base
    parameters again: the move is null to first order only, so the
    measurements change at second order (for the tracker frame's six,
    rotations of tenths of a milliradian: well below a micrometre).
    """
    poses, index = rows.poses()
    rank = structural_rank(base, rows, start.frame, with_frame, start if not np.any(theta0) else None)
    J = full_jacobian(start, rows, index, with_frame)
    pinned = noise_rank(decompose(J, rank), sigma_mm)  # the directions the stated noise pins
    cols = _base_columns(decompose(J, pinned), J)
    state, converged, its = _gauss_newton(base, rows, start, cols, with_frame, max_iter, sigma_mm)
    if not converged:
        return state, converged, its, pinned
    rank = pinned
    J = full_jacobian(state, rows, index, with_frame)
    dec = decompose(J)  # the directions null here, to first order
    quieter = min(sigma_mm, math.sqrt(state.ssr / max(3 * len(rows) - pinned, 1)))  # the data may beat the claim
    wide_rank = noise_rank(dec, quieter)
    if wide_rank > len(cols):  # more directions pinned by the noise the data show: kept when they converge quickly
        wide = _base_columns(decompose(J, wide_rank), J)
        more_state, ok, more = _gauss_newton(base, rows, state, wide, with_frame, WEAK_ITER, sigma_mm)
        its += more
        if ok and more_state.ssr <= state.ssr:
            state, cols, rank = more_state, wide, wide_rank
            dec = decompose(full_jacobian(state, rows, index, with_frame))
    n = len(PARAMETERS) + (6 if with_frame else 0)
    x = np.concatenate([state.theta - theta0, np.zeros(6)])[:n]
    shift = _least_norm_shift(dec, x)
    frame = state.frame.updated(shift[48:]) if with_frame else state.frame
    moved = _evaluate(base, state.theta + shift[:48], frame, rows, poses, index, state.solved.Q)
    if moved is None:
        return state, converged, its, rank
    polished, converged2, more = _gauss_newton(base, rows, moved, cols, with_frame, max(max_iter - its, 1), sigma_mm)
    if not converged2 or polished.ssr > state.ssr + max(COST_RTOL * state.ssr, CHI2_TOL * sigma_mm**2):
        return state, converged, its + more, rank  # the least-norm move costs fit: keep the fitted estimate
    return polished, True, its + more, rank


#: Probe strokes around home (mm) for the rank the targets allow with plenty of poses.
_PROBE = np.array([[a, b, c] for a in (-120, 0, 120) for b in (-120, 0, 120) for c in (-120, 0, 120)], dtype=float)


def identifiable_count(machine, targets_mm: np.ndarray, frame: Frame, with_frame: bool) -> int:
    """The number of identifiable parameters (frame counted) for these targets with plenty of poses.

    The rank of the identification Jacobian at 27 stroke triples around the
    home pose, every target at each: what the data could identify at best.
    """
    solved = measurement.solve_poses(machine, np.asarray(machine.params.home_rho) + _PROBE)
    keep = np.flatnonzero(solved.ok)
    solved = measurement.Solved(
        solved.rho_mm[keep], solved.Q[keep], [solved.status[k] for k in keep], solved.P_mm[keep], solved.R[keep]
    )
    T = len(targets_mm)
    index = np.repeat(np.arange(len(keep)), T)
    tg = np.tile(targets_mm, (len(keep), 1))
    Jm = np.einsum("ij,njp->nip", frame.R, measurement.jacobian(machine, solved, index, tg))
    if with_frame:
        y = frame.apply(measurement.positions(solved, index, tg))
        Jm = np.concatenate([Jm, measurement.frame_jacobian(frame, y)], axis=2)
    return decompose(Jm.reshape(3 * len(index), -1)).rank


def _subset(rows: data.Rows, keep: np.ndarray) -> data.Rows:
    return data.Rows(rows.rho_mm[keep], rows.target_mm[keep], rows.position_mm[keep], rows.source)


def _stats(residual: np.ndarray) -> dict:
    norms = np.linalg.norm(residual, axis=1)
    return {
        "rms_mm": float(math.sqrt((norms**2).mean())),
        "max_mm": float(norms.max()),
        "per_axis_rms_mm": [float(v) for v in np.sqrt((residual**2).mean(axis=0))],
    }


@measurement.one_blas_thread
def fit(
    base: params.Params,
    rows: data.Rows,
    *,
    positions_in: str = "tracker",
    sigma_mm: float = 0.010,
    max_iter: int = MAX_ITER,
    workspace_draws: int = WORKSPACE_DRAWS,
    seed: int = 0,
) -> Calibration:
    """Identify the deviations (and the tracker frame) from measured target positions.

    Args:
        base: the input model (its own deviations are the starting point).
        rows: the measurements (commanded strokes, targets in the platform frame, measured positions, mm).
        positions_in: ``tracker`` (positions in the tracker's unknown frame, identified too) or ``machine``.
        sigma_mm: the measurement noise, sigma of one coordinate, mm.
        max_iter: Gauss-Newton iterations allowed.
        workspace_draws: random stroke triples for the predicted accuracy (0: none).
        seed: the seed of those draws.

    Returns:
        a :class:`Calibration` (``status`` ``not_converged`` is a result, not an error).

    Raises:
        InputError: bad rows (a stroke outside the stroke, a pose where the input model does not assemble,
            fewer rows than identifiable parameters), naming the row and column; a bad ``positions_in`` or ``sigma_mm``.
    """
    with_frame, theta0, machine0, (start, needed) = _prepare(base, rows, positions_in, sigma_mm)
    targets = np.unique(rows.target_mm, axis=0)
    settings = (with_frame, max_iter, sigma_mm)
    state, converged, iterations, rank = _iterate(base, rows, theta0, start, *settings)
    outliers, used = _outliers(rows, state, sigma_mm, needed)
    if outliers:
        rows = _subset(rows, used)
        state, converged, more, rank = _refit(base, rows, theta0, state, (converged, rank), *settings)
        iterations += more
        start = _nominal_without_outliers(base, theta0, start.frame, rows, machine0, with_frame)
    dec = decompose(full_jacobian(state, rows, rows.poses()[1], with_frame), rank)
    nominal = _stats(start.residual)
    report = _report(base, rows, state, dec, nominal, converged, iterations, with_frame, sigma_mm, outliers, theta0)
    workspace = _workspace(state, dec, sigma_mm, targets, (workspace_draws, seed), with_frame)
    if workspace_draws:
        report["predicted_accuracy"] = _accuracy_summary(workspace[1])
    return Calibration(
        "converged" if converged else "not_converged",
        state.theta,
        state.frame,
        report,
        base,
        state.machine,
        rows,
        workspace,
        start.residual,
        state.residual,
        iterations=int(iterations),
        positions_in=positions_in,
    )


def _workspace(state, dec, sigma_mm: float, targets, draws: tuple[int, int], with_frame: bool):
    """The predicted error over the workspace from the parameters' covariance (:func:`predicted_accuracy`).

    ``draws`` is (stroke triples, seed); with none, empty arrays.
    """
    n, seed = draws
    if not n:
        return np.zeros((0, 3)), np.zeros(0)
    cov = _covariance(dec, sigma_mm, len(PARAMETERS) + (6 if with_frame else 0))
    return predicted_accuracy(state.machine, state.frame, cov, targets, n, seed, with_frame)


def _prepare(base: params.Params, rows: data.Rows, positions_in: str, sigma_mm: float):
    """The inputs checked; (with_frame, the input deviations, the input machine, :func:`_start` on them)."""
    _check_inputs(base, rows, positions_in, sigma_mm)
    with_frame = positions_in == "tracker"
    theta0 = tl.deviation_vector(base.deviations)
    machine0 = measurement.build(base, theta0)
    return with_frame, theta0, machine0, _start(base, rows, theta0, machine0, with_frame)


def _start(base, rows: data.Rows, theta0, machine0, with_frame: bool) -> tuple[_State, int]:
    """The input model's state on the rows, and the identifiable count the rows must reach.

    With ``with_frame`` the frame is the rigid registration of the input model's prediction on the measured points.

    Raises:
        InputError: a pose where the input model does not assemble, or fewer rows than the identifiable count.
    """
    poses, index = rows.poses()
    solved0 = measurement.solve_poses(machine0, poses)
    if not solved0.ok.all():
        raise _unassembled_error(rows, poses, index, solved0, "the input model")
    p0 = measurement.positions(solved0, index, rows.target_mm)
    frame0 = measurement.registration(p0, rows.position_mm) if with_frame else Frame.identity()
    needed = _check_enough_rows(rows, machine0, np.unique(rows.target_mm, axis=0), frame0, with_frame)
    return _evaluate(base, theta0, frame0, rows, poses, index, solved0.Q, machine0), needed


def _refit(base, rows, theta0, state: _State, fitted: tuple[bool, int], with_frame, max_iter, sigma_mm):
    """The fit repeated on the rows kept, from ``state``; (state, converged, iterations, rank).

    When the rows kept do not assemble from ``state``, ``state`` and the ``fitted`` (converged, rank) stand.
    """
    poses, index = rows.poses()
    start = _evaluate(base, state.theta, state.frame, rows, poses, index, None)
    if start is None:
        return state, fitted[0], 0, fitted[1]
    return _iterate(base, rows, theta0, start, with_frame, max_iter, sigma_mm)


def _nominal_without_outliers(base, theta0, frame0: Frame, rows, machine0, with_frame: bool):
    """The input model's evaluation on the rows kept, in its best rigid frame on them (the nominal residual)."""
    poses, index = rows.poses()
    start = _evaluate(base, theta0, frame0, rows, poses, index, None, machine0)
    frame_nom = measurement.registration(start.predicted @ frame0.R - frame0.R.T @ frame0.c, rows.position_mm)
    return _evaluate(base, theta0, frame_nom if with_frame else frame0, rows, poses, index, None, machine0)


def _check_enough_rows(rows: data.Rows, machine0, targets: np.ndarray, frame0: Frame, with_frame: bool) -> int:
    """The number of identifiable parameters (frame included) of these targets; refuses fewer rows than that."""
    needed = identifiable_count(machine0, targets, frame0, with_frame)
    if len(rows) < needed:
        raise InputError(
            f"{rows.source or '<rows>'}: {len(rows)} rows, fewer than the {needed} identifiable parameters "
            f"(frame included) of these targets",
            parameter="measurements",
            value=len(rows),
        )
    return needed


def _outliers(rows: data.Rows, state, sigma_mm: float, needed: int) -> tuple[list[dict], np.ndarray]:
    """The rows set aside as outliers, and the indices of the rows kept.

    A row is set aside when its residual lies beyond :data:`OUTLIER_SIGMA`
    sigma: the worst first, at most :data:`OUTLIER_FRACTION` of the rows, and
    only while enough rows remain for the identifiable parameters.
    """
    used = np.arange(len(rows))
    worst = np.abs(state.residual).max(axis=1)
    flagged = np.flatnonzero(worst > OUTLIER_SIGMA * sigma_mm)
    if len(flagged):
        flagged = flagged[np.argsort(-worst[flagged])][: int(OUTLIER_FRACTION * len(rows))]
    if not (len(flagged) and len(rows) - len(flagged) >= needed):
        return [], used
    outliers = [
        {
            "row": int(k) + 1,
            "rho_mm": [float(v) for v in rows.rho_mm[k]],
            "target_mm": [float(v) for v in rows.target_mm[k]],
            "residual_mm": [float(v) for v in state.residual[k]],
        }
        for k in sorted(flagged)
    ]
    return outliers, np.setdiff1d(used, flagged)


def _accuracy_summary(err: np.ndarray) -> dict:
    """``predicted_accuracy`` of calibration.json from the predicted errors (mm) over the workspace's poses."""
    if not len(err):
        return {"rms_mm": None, "p95_mm": None, "max_mm": None, "poses": 0, "rule": _ACCURACY_RULE}
    return {
        "rms_mm": float(np.sqrt((err**2).mean())),
        "p95_mm": float(np.percentile(err, 95)),
        "max_mm": float(err.max()),
        "poses": int(len(err)),
        "rule": _ACCURACY_RULE,
    }


_ACCURACY_RULE = (
    "per feasible pose (random strokes, every constraint, tool 0), the largest over the measured targets of "
    "sqrt(trace(J C J^T)), J the target's Jacobian (deviations and frame), C the parameters' covariance"
)


def _covariance(dec: Decomposition, sigma_mm: float, n: int) -> np.ndarray:
    """sigma^2 (J^T J)^+ in the parameters' units, projected as the least-norm rule projects the estimate."""
    r = dec.rank
    Vr = dec.V[:, :r] / dec.D[:, None]
    C = sigma_mm**2 * (Vr / dec.s[:r] ** 2) @ Vr.T
    N = dec.null
    if N.shape[1]:
        w = _least_norm_weights(n)
        Pi = np.eye(n) - N @ np.linalg.pinv(w[:, None] * N) @ np.diag(w)
        C = Pi @ C @ Pi.T
    return C


def predicted_accuracy(machine, frame: Frame, cov: np.ndarray, targets, draws: int, seed: int, with_frame: bool):
    """The predicted error (mm) of the targets at feasible random poses of the identified machine.

    Args:
        machine: the identified machine.
        frame: the identified tracker frame.
        cov: the parameters' covariance (48 or 54 square), their units.
        targets: targets (T, 3), mm, platform frame.
        draws: random stroke triples drawn (the feasible ones are kept).
        seed: their seed.
        with_frame: ``cov`` counts the frame's six.

    Returns:
        (P (K, 3) mm, error (K,) mm): the platform centres and, per pose, the
        largest over ``targets`` of ``sqrt(trace(J C J^T))``.
    """
    rho, _ = measurement.feasible_strokes(machine, draws, tool_mm=0.0, collisions="coal", seed=seed)
    if not len(rho):
        return np.zeros((0, 3)), np.zeros(0)
    solved = measurement.solve_poses(machine, rho)
    keep = np.flatnonzero(solved.ok)
    err = np.zeros(len(keep))
    sub = measurement.Solved(
        solved.rho_mm[keep], solved.Q[keep], [solved.status[k] for k in keep], solved.P_mm[keep], solved.R[keep]
    )
    for t in np.atleast_2d(targets):
        index = np.arange(len(keep))
        tg = np.tile(t, (len(keep), 1))
        Jm = np.einsum("ij,njp->nip", frame.R, measurement.jacobian(machine, sub, index, tg))
        if with_frame:
            y = frame.apply(measurement.positions(sub, index, tg))
            Jm = np.concatenate([Jm, measurement.frame_jacobian(frame, y)], axis=2)
        var = np.einsum("nip,pq,niq->n", Jm, cov, Jm)
        err = np.maximum(err, np.sqrt(np.maximum(var, 0.0)))
    return sub.P_mm, err


# -- the unidentifiable combinations in words ---------------------------------


def _guideway_turn(base_theta: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """d(a, b) (3, 2) in degrees that turns each guideway axis u_i by the small rotation ``omega`` (rad)."""
    out = np.zeros((3, 2))
    for i in range(3):
        a, b = np.radians(base_theta[42 + 2 * i : 44 + 2 * i])
        u = np.array([math.sin(b), -math.sin(a) * math.cos(b), math.cos(a) * math.cos(b)])
        du_da = np.array([0.0, -math.cos(a) * math.cos(b), -math.sin(a) * math.cos(b)])
        du_db = np.array([math.cos(b), math.sin(a) * math.sin(b), -math.cos(a) * math.sin(b)])
        d, *_ = np.linalg.lstsq(np.c_[du_da, du_db], np.cross(omega, u), rcond=None)
        out[i] = np.degrees(d)
    return out


_WHOLE_TRANSLATION = (
    "a translation of the whole machine along its {axis} axis (every base joint centre "
    "A_ij moved alike): the tracker frame's translation absorbs it"
)
_WHOLE_ROTATION = (
    "a rotation of the whole machine about its {axis} axis through the origin (the base "
    "joint centres turned, the guideways tilted with them): the tracker frame's rotation absorbs it"
)
_PLATFORM_ROTATION = (
    "a rotation of the platform joint centres b_ij about the platform frame's {axis} axis: "
    "it turns the platform about P without moving P, so targets at (or on a line through) P cannot "
    "see it; measure targets away from P"
)


def named_combinations(p: params.Params, theta: np.ndarray, frame: Frame, with_frame: bool):
    """Candidate unidentifiable combinations (vector in the parameters' units, sentence).

    Each moves some deviations (and the frame) so that, to first order, the
    measurements of the kind named do not change; which of them the data
    leave unidentified is decided by the rank decision (:func:`describe_null`).
    In this order: the whole machine's translations and rotations (absorbed
    by the tracker frame, ``with_frame`` only), then the platform's rotations about P.
    """
    n = 48 + (6 if with_frame else 0)
    A0 = np.array([p.base_joint_built(rod, 0.0) for rod in params.RODS])
    B0 = np.array([p.platform_joint_built(rod) for rod in params.RODS])
    out = []
    kinds = [_WHOLE_TRANSLATION, _WHOLE_ROTATION] if with_frame else []
    for words in kinds + [_PLATFORM_ROTATION]:
        for k, axis in enumerate("xyz"):
            w = np.zeros(3)
            w[k] = 1.0
            v = np.zeros(n)
            if words is _WHOLE_TRANSLATION:
                v[[3 * j + k for j in range(6)]] = 1.0
                v[51:54] = -frame.R[:, k]
            elif words is _WHOLE_ROTATION:
                v[:18] = np.cross(w, A0).reshape(-1)
                v[42:48] = _guideway_turn(theta, w).reshape(-1)
                v[48:51] = -frame.R @ w
            else:
                v[18:36] = np.cross(w, B0).reshape(-1)
            out.append((v, words.format(axis=axis)))
    return out


#: A remaining unidentifiable direction is named a rod shift when it lies this close (scaled, unit norm) to their span.
ROD_SHIFT_TOL = 0.05
ROD_SHIFT_WORDS = (
    "rods moved along x as a whole (A_ij and b_ij by the same amount, in these proportions): on a platform that turns "
    "about x only, no rod's constraint changes; only the platform's small parasitic rotations about y and z see it"
)


def rod_shift_combinations(with_frame: bool) -> np.ndarray:
    """The six rod shifts along x (n, 6): A_ij.x and b_ij.x of one rod moved together by 1 mm."""
    n = 48 + (6 if with_frame else 0)
    V = np.zeros((n, 6))
    for j in range(6):
        V[3 * j, j] = V[18 + 3 * j, j] = 1.0
    return V


def describe_null(dec: Decomposition, p: params.Params, theta, frame, with_frame: bool) -> list[dict]:
    """The unidentifiable combinations in words: the named ones that the data leave unidentified, then the rest."""
    Ns = dec.null_scaled
    k = Ns.shape[1]
    if not k:
        return []
    names = list(PARAMETERS) + (list(FRAME_PARAMETERS) if with_frame else [])
    out, taken = [], np.zeros((Ns.shape[0], 0))
    for v, words in named_combinations(p, theta, frame, with_frame):
        vs = v * dec.D
        vs = vs / np.linalg.norm(vs)
        if np.linalg.norm(vs - Ns @ (Ns.T @ vs)) < 1e-6:
            basis = np.c_[taken, vs]
            if np.linalg.matrix_rank(basis, tol=1e-6) > taken.shape[1]:
                taken = basis
                out.append({"combination": words, "parameters": _terms(v, names)})
    if taken.shape[1] < k:
        rods = rod_shift_combinations(with_frame)
        U = _rest_of_null(Ns, taken)[:, : k - taken.shape[1]]
        G = np.linalg.qr(np.c_[taken, rods * dec.D[:, None]])[0]
        U = U @ np.linalg.svd(G.T @ U)[2].T  # the rest's basis turned to face the rod shifts, nearest first
        for j in range(k - taken.shape[1]):
            u = U[:, j]
            if np.linalg.norm(u - G @ (G.T @ u)) < ROD_SHIFT_TOL:
                out.append({"combination": ROD_SHIFT_WORDS, "parameters": _terms(u / dec.D, names)})
                taken = np.c_[taken, u]
    if taken.shape[1] < k:
        U = _rest_of_null(Ns, taken)
        seen = np.linalg.norm(dec.s[:, None] * (dec.V[:, : len(dec.s)].T @ U), axis=0) > RANK_TOL * dec.s[0]
        for j in range(k - taken.shape[1]):
            words = NOISE_WORDS.format(bound=STD_BOUND_MM) if seen[j] else NULL_WORDS
            out.append({"combination": words, "parameters": _terms(U[:, j] / dec.D, names)})
    return out


NULL_WORDS = (
    "a combination found by the rank decision alone (no physical name): moving these "
    "deviations together in these proportions leaves every measurement unchanged"
)
NOISE_WORDS = (
    "a combination these poses and targets see so weakly that the stated noise leaves it unknown to more than "
    "{bound:.3g} mm (1 sigma): moving these deviations together in these proportions changes the measurements by "
    "less than the noise; held at the input model's values (measure more or farther-spread poses, or targets away "
    "from P, to identify it)"
)


def _rest_of_null(Ns: np.ndarray, taken: np.ndarray) -> np.ndarray:
    """The left singular vectors of what the null space ``Ns`` leaves orthogonal to the combinations ``taken``."""
    Q = np.linalg.qr(taken)[0] if taken.shape[1] else np.zeros((Ns.shape[0], 0))
    return np.linalg.svd(Ns - Q @ (Q.T @ Ns), full_matrices=False)[0]


def _terms(v: np.ndarray, names: list[str]) -> dict:
    """The combination's coefficients, largest first, scaled so that the largest is 1, every non-zero one kept.

    Small coefficients are not rounded away: a frame rotation (rad) beside a
    joint centre's move (mm) over a 1 m lever is 1e-3 of it, and dropping it
    makes the combination no longer null.
    """
    v = v / np.abs(v).max()
    return {names[i]: float(v[i]) for i in np.argsort(-np.abs(v), kind="stable") if abs(v[i]) > 1e-12}


def _report(base, rows, state, dec, nominal, converged, iterations, with_frame, sigma, outliers, theta0):
    n = len(PARAMETERS) + (6 if with_frame else 0)
    rank = dec.rank
    dof = 3 * len(rows) - rank
    ssr = state.ssr
    cov = _covariance(dec, sigma, n)
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    Ns = dec.null_scaled
    identifiable = np.abs(Ns).max(axis=1) < 1e-6 if Ns.shape[1] else np.ones(n, dtype=bool)
    names = list(PARAMETERS) + (list(FRAME_PARAMETERS) if with_frame else [])
    _, _, piv = scipy.linalg.qr(
        full_jacobian(state, rows, rows.poses()[1], with_frame) / dec.D, pivoting=True, mode="economic"
    )
    chi2 = ssr / sigma**2
    p_value = float(scipy.stats.chi2.sf(chi2, dof)) if dof > 0 else 0.0
    s_id = dec.s[:rank]
    return {
        "status": "converged" if converged else "not_converged",
        "measurements": int(len(rows)),
        "poses": int(len(rows.poses()[0])),
        "parameters": [
            {
                "name": name,
                "unit": unit,
                "estimate": float(state.theta[k]),
                "std": float(std[k]),
                "identifiable": bool(identifiable[k]),
            }
            for k, (name, unit) in enumerate(zip(PARAMETERS, PARAMETER_UNITS))
        ],
        "rank": int(rank),
        "base_parameters": [names[i] for i in sorted(piv[:rank])],
        "unidentifiable": describe_null(dec, state.machine.params, state.theta, state.frame, with_frame),
        "condition_number": float(s_id[0] / s_id[-1]),
        "observability": observability(s_id, 3 * len(rows)),
        "tracker_from_machine": state.frame.matrix().tolist(),
        "residual": _stats(state.residual),
        "nominal_residual": nominal,
        "noise_estimate_mm": float(math.sqrt(ssr / dof)) if dof > 0 else 0.0,
        "chi2": {"value": float(chi2), "dof": int(dof), "p_value": p_value},
        "model_adequate": bool(p_value >= ADEQUATE_P),
        "outliers": {
            "rows": outliers,
            "rule": f"a row whose residual has a coordinate beyond {OUTLIER_SIGMA:g} sigma ({OUTLIER_SIGMA * sigma:g} "
            f"mm) after the first fit is set aside, at most {OUTLIER_FRACTION:.0%} of the rows (the worst first), "
            "and the fit repeated once without them",
        },
        "predicted_accuracy": {"rms_mm": None, "p95_mm": None, "max_mm": None},
    }


#: How the deviations are set along the unidentifiable directions (stated on the page and in the docs).
LEAST_NORM_RULE = (
    "along the unidentifiable directions the deviations' change from the input model is the smallest in "
    "mm (a guideway tilt counted as the mm it moves a slider over 1000 mm); the frame is not counted"
)

#: How the rank is counted (stated on the page and in the docs).
RANK_RULE = (
    f"rank = the identifiable directions, counted on the column-scaled Jacobian (frame included): its singular "
    f"directions above {RANK_TOL:g} of the largest (the ideal machine's count at these poses), largest first, up to "
    f"the first whose predicted 1-sigma uncertainty sigma / s_i, in the least-norm rule's units, exceeds "
    f"{STD_BOUND_MM:.3g} mm (a third of the plausibility bound on a deviation); sigma is the stated noise, or the "
    f"noise estimate when the data show less (more directions then kept only when they converge in {WEAK_ITER} steps); "
    f"base_parameters = that many columns a pivoted QR picks, the ones iterated, the others held at the input model's "
    f"values and then moved along the exactly null directions to the least-norm solution"
)


# -- the identified model file ------------------------------------------------

_TABLE = re.compile(r"^\s*\[\s*([A-Za-z0-9_.\"' -]+?)\s*\]\s*(#.*)?$")


def model_text(base: params.Params, theta: np.ndarray, note: str) -> str:
    """The input model file's text with its ``[deviations]`` table replaced by ``theta`` (all 48 values).

    Every other line is kept as written. Raises :class:`VerneError` when the
    file's deviations are written in a way this cannot replace (not as a
    ``[deviations]`` table).
    """
    text = Path(base.source).read_text(encoding="utf-8") if base.source else None
    if text is None:
        raise VerneError("the input model has no file to copy")
    lines = text.splitlines()
    kept, inside = [], False
    for line in lines:
        m = _TABLE.match(line)
        if m:
            inside = m.group(1).strip() == "deviations"
        if not inside:
            kept.append(line)
    while kept and not kept[-1].strip():
        kept.pop()
    raw = tl.with_deviations(measurement.ideal_raw(base), theta)["deviations"]
    table = [f"# {line}" for line in note.splitlines()] + ["[deviations]"]
    for key in params.DEVIATION_KEYS:
        value = raw[key]
        table.append(
            f"{key} = "
            + (f"{value!r}" if not isinstance(value, list) else "[" + ", ".join(repr(float(c)) for c in value) + "]")
        )
    out = "\n".join(kept) + "\n\n" + "\n".join(table) + "\n"
    parsed = tomllib.loads(out)
    rest = {k: v for k, v in parsed.items() if k != "deviations"}
    if rest != measurement.ideal_raw(base):
        raise VerneError(f"{base.source}: its deviations are not a plain [deviations] table; cannot rewrite it")
    return out
