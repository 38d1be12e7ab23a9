"""The check of a part program's points: the controller's strokes, the machine's verdict, the speeds.

At every interpolated point (:mod:`verne_mb.program.path`) of a block:

1. the **controller** (its own model: ``--controller``) computes the strokes
   that put its tool tip U = P + R (0, 0, l_p1 + l_u) at the programmed
   point of the machine frame: the closed form
   (:func:`verne_mb.kinematics.analytic.ik_of_tool_tip`) on an ideal model,
   the vectorised inverse kinematics of the machine as built (its six
   distance equations, :func:`verne_mb.kinematics.distance_equations.solve_strokes`,
   seeded by the closed form: what
   :func:`verne_mb.kinematics.inverse.strokes_of_many_points` answers, with
   the pose) on one as built; where it finds none, the point is
   ``unreachable``. When machine and controller are one model, the
   controller's pose is the machine's: the multibody solve starts from it
   exactly;
2. the **machine** (``--model``) is solved at those strokes on the multibody
   model and judged by the full verdict
   (:meth:`verne_mb.verdict.checker.Checker.check_batch`, with the table's
   angles); the position error is |actual tool tip - programmed| (mm,
   machine frame), 0 by definition when machine and controller are one model;
3. the **speeds** come from the feed: t is proportional to time over a
   block (:mod:`verne_mb.program.path`), so each slider's speed is
   |d rho_i / dt| / T with T the block's duration (its program-frame length
   over the feed; a table-only move: its turn sqrt(dA^2 + dC^2) over the feed
   in degrees per minute), and the table's is max(|dA|, |dC|) / T. A G0 (and
   G28) moves at ``rapid_feed``, slowed where a slider or a table axis
   would exceed its limit: it never fails on speed.

At one point the first failing of :data:`ORDER_BEFORE`, the verdict's own
order, then :data:`ORDER_AFTER` is named. Units: mm, mm/s, degrees, seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from verne_mb.exceptions import InputError
from verne_mb.kinematics import analytic, closure, distance_equations
from verne_mb.program.path import BlockPath
from verne_mb.verdict.checker import Checker

#: The program's constraints named before the verdict's at one point, in their order.
ORDER_BEFORE = ("table_range", "unreachable")
#: The program's constraints named after the verdict's.
ORDER_AFTER = ("table_speed", "slider_speed")
#: Most points judged in one call of the verdict (its memory grows with the batch: about 16 kB a point); twice
#: the run's chunk, so that only a long block is cut.
BATCH_POINTS = 8000
#: The motions that move at the rapid feed, slowed to every speed limit.
RAPID = ("G0", "G28")
#: What each program constraint means (docs, page).
MEANINGS = {
    "table_range": "the table's A (or C) outside its range",
    "unreachable": "the controller's inverse kinematics finds no strokes that put the tool tip there",
    "table_speed": "a table axis faster than the table's speed_max at the programmed feed",
    "slider_speed": "a slider faster than slider_speed_max at the programmed feed",
}


@dataclass(frozen=True)
class Limits:
    """The model's speed limits and table (mm/s, mm/min, deg, deg/s, mm)."""

    slider_speed_max: float
    rapid_feed: float
    pivot_mm: np.ndarray
    a_range_deg: tuple[float, float]
    c_range_deg: tuple[float, float] | None
    table_speed_max: float


def limits_of(p) -> Limits:
    """The program keys of model ``p``.

    Raises:
        InputError: (naming ``--model``) a key the check needs is not in the model file.
    """
    for key in ("slider_speed_max", "rapid_feed", "table"):
        if getattr(p, key, None) is None:
            raise InputError(
                f"the model file gives no '{key}', which checking a program needs (see docs/model.md)",
                parameter="p",
                value=key,
            )
    t = p.table
    return Limits(
        float(p.slider_speed_max),
        float(p.rapid_feed),
        np.asarray(t.pivot_mm, dtype=float),
        tuple(t.a_range_deg),
        None if t.c_range_deg is None else tuple(t.c_range_deg),
        float(t.speed_max_deg_s),
    )


@dataclass
class PointResults:
    """What the check found at the n points of one block.

    Attributes:
        rho_mm: (n, 3) the controller's strokes (NaN: unreachable).
        tool_tip_mm: (n, 3) the machine's actual tool tip, machine frame (NaN where not assembled).
        error_mm: (n,) |actual - programmed| tool tip, mm (NaN where not assembled).
        slider_speed_mm_s: (n, 3) |d rho_i / dt|, mm/s. status: (n,) "ok" or the constraint named there.
        duration_s: the block's duration. feed_limit: the largest feed keeping every speed limit
            (mm/min, a table-only move deg/min; None: no limit reached, or a dwell).
    """

    rho_mm: np.ndarray
    tool_tip_mm: np.ndarray
    error_mm: np.ndarray
    slider_speed_mm_s: np.ndarray
    status: np.ndarray
    duration_s: float
    feed_limit: float | None


class ProgramChecker:
    """Checks the points of blocks on a machine driven by a controller (two models, perhaps one).

    Args:
        machine_params: the machine (``--model``). controller_params: the controller's model
            (``--controller``; None: the machine's own).
        tool_mm: tool length l_u, mm. collisions: ``"coal"`` or ``"paper"``.
    """

    def __init__(self, machine_params, controller_params=None, tool_mm: float = 0.0, collisions: str = "coal"):
        self.machine = closure.build(machine_params)
        self.checker = Checker(self.machine)
        self.controller = machine_params if controller_params is None else controller_params
        self.same_model = controller_params is None or controller_params == machine_params
        self.limits = limits_of(machine_params)
        self.tool_mm = float(tool_mm)
        self.collisions = collisions
        self.d_pu_mm = self.controller.l_p1 + self.tool_mm
        #: the workpiece stock (:class:`verne_mb.program.stock.Stock`), an obstacle; None: no stock
        self.stock = None

    def home_tool_tip(self) -> np.ndarray:
        """The controller's tool tip (3,), mm, machine frame, at the model's home strokes."""
        rho = np.asarray(self.controller.home_rho, dtype=float).reshape(1, 3)
        if self.controller.deviated:
            pose, _ = distance_equations.solve_pose(rho, self.controller)
            R = closure.matrices_from_rpy_deg(pose[:, 3:])
            return pose[0, :3] + R[0, :, 2] * self.d_pu_mm
        X, _ = analytic.fk(rho, self.controller)
        return np.array(analytic.tool_tip(X[0, 0], X[0, 1], X[0, 2], X[0, 3], self.d_pu_mm), dtype=float)

    def strokes(self, points_mm) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The controller's strokes of tool-tip points (N, 3), machine frame, and its pose there.

        Returns rho (N, 3) mm, where it found them (N,), and the platform's
        P (N, 3) mm and R (N, 3, 3) (NaN where not found).
        """
        U = np.asarray(points_mm, dtype=float).reshape(-1, 3)
        c = self.controller
        if c.deviated:
            rho, angles, ok = distance_equations.solve_strokes(U, c, self.d_pu_mm)
            R = closure.matrices_from_rpy_deg(angles)
        else:
            rho, alpha, _, ok = analytic.ik_of_tool_tip(U, self.d_pu_mm, c)
            R = closure.matrices_from_rpy_deg(np.c_[alpha, np.zeros((len(U), 2))])
        return rho, ok, U - R[:, :, 2] * self.d_pu_mm, R

    def verdict(self, rho_mm, ac_deg, q0=None):
        """The machine's verdict at strokes (N, 3) with the table at (N, 2) degrees (``q0``: exact configurations)."""
        return self.checker.check_batch(rho_mm, self.tool_mm, self.collisions, q0=q0, table_deg=ac_deg)

    def check(self, paths: list[BlockPath]) -> list[PointResults]:
        """The results of many blocks' points, computed in batches of at most :data:`BATCH_POINTS`."""
        U = np.concatenate([p.machine_mm for p in paths])
        U_next = np.concatenate([p.machine_next_mm for p in paths])
        ac = np.concatenate([p.ac_deg for p in paths])
        pieces = [
            self._points(U[k : k + BATCH_POINTS], U_next[k : k + BATCH_POINTS], ac[k : k + BATCH_POINTS])
            for k in range(0, len(U), BATCH_POINTS)
        ]
        names = pieces[0][3]
        rho, rho_next, bad, tip = (np.concatenate([piece[i] for piece in pieces]) for i in (0, 1, 2, 4))
        err = np.linalg.norm(tip - U, axis=1) if not self.same_model else np.where(np.isfinite(tip[:, 0]), 0.0, np.nan)
        out, at = [], 0
        for p in paths:
            sl = slice(at, at + len(p))
            out.append(self._block(p, rho[sl], rho_next[sl], bad[sl], names, tip[sl], err[sl]))
            at += len(p)
        return out

    def _points(self, U, U_next, ac):
        """One batch of points (machine frame, mm) and their neighbours: strokes of both, failures, names, tips."""
        n = len(U)
        rho, ok, P, R = self.strokes(np.concatenate([U, U_next]))
        q0 = None
        if self.same_model:  # the controller's pose is the machine's: its configuration, exact
            q0 = self.machine.aim_rods(rho[:n] * 1e-3, P[:n] * 1e-3, R[:n])
        bad, names, tip = self._judged(rho[:n], ok[:n], ac, q0)
        return rho[:n], rho[n:], bad, names, tip

    def _judged(self, rho, ok, ac, q0=None) -> tuple[np.ndarray, tuple[str, ...], np.ndarray]:
        """(N, K) failures of every constraint but the speeds, their names, and the actual tool tips (N, 3)."""
        lim = self.limits
        N = len(rho)
        out_a = (ac[:, 0] < lim.a_range_deg[0]) | (ac[:, 0] > lim.a_range_deg[1])
        if lim.c_range_deg is not None:
            out_a |= (ac[:, 1] < lim.c_range_deg[0]) | (ac[:, 1] > lim.c_range_deg[1])
        tip = np.full((N, 3), np.nan)
        idx = np.flatnonzero(ok)
        bv = self.verdict(rho[idx], ac[idx], None if q0 is None else q0[idx]) if len(idx) else None
        vnames = tuple(bv.names if bv is not None else self._names())
        if bv is None and self.stock is not None and "collision" not in vnames:
            vnames += ("collision",)  # the column the stock adds, as on a batch with solved points
        verdict_bad = np.zeros((N, len(vnames)), dtype=bool)
        if bv is not None:
            verdict_bad[idx] = bv.violated
            tip[idx] = bv.tool_tip
            if self.stock is not None:
                vnames, verdict_bad = self._with_stock(bv, idx, ac, tuple(vnames), verdict_bad)
        bad = np.column_stack([out_a, ~ok, verdict_bad])
        return bad, ORDER_BEFORE + tuple(vnames), tip

    def _with_stock(self, bv, idx, ac, vnames, verdict_bad):
        """The verdict's failures with the stock's hits counted as ``collision`` (a column added if absent)."""
        closed = bv.state.closed
        hit = np.zeros(len(verdict_bad), dtype=bool)
        hit[idx[closed]] = self.stock.hits(bv.state.q[closed], ac[idx[closed]])
        if "collision" not in vnames:
            return vnames + ("collision",), np.column_stack([verdict_bad, hit])
        verdict_bad[:, vnames.index("collision")] |= hit
        return vnames, verdict_bad

    def _names(self) -> tuple[str, ...]:
        from verne_mb.verdict.constraints import constraint_names

        return constraint_names(self.collisions)

    def _block(self, p: BlockPath, rho, rho_next, bad, names, tip, err) -> PointResults:
        """One block's results from its points' strokes (and their neighbours'), failures and tool tips."""
        dt = np.abs(p.t_next - p.t)
        with np.errstate(invalid="ignore", divide="ignore"):
            drho = np.abs(rho_next - rho) / np.where(dt > 0, dt, np.nan)[:, None]  # mm per unit t
        drho = np.where(np.isfinite(drho), drho, 0.0)
        dac = float(np.abs(p.dac_dt_deg).max())  # deg per unit t
        rapid = p.block.motion in RAPID
        T, limit = self._duration(p, float(drho.max(initial=0.0)), dac)
        rate = np.full(len(p), 1.0 / T if T > 0 else 0.0)  # unit t per second at each point
        if rapid and T > 0:
            rate, T = self._rapid_rate(p, drho, dac, T)
        speed = drho * rate[:, None]
        if rapid:  # slowed to the limit: at most the limit, not an ulp above it by rounding
            speed = np.minimum(speed, self.limits.slider_speed_max)
        lim = self.limits
        over_table = (not rapid) & (dac * rate > lim.table_speed_max * (1 + 1e-12))
        over_slider = (not rapid) & (speed.max(axis=1) > lim.slider_speed_max * (1 + 1e-12))
        full = np.column_stack([bad, over_table, over_slider])
        all_names = np.array(names + ORDER_AFTER + ("ok",))
        first = np.where(full.any(axis=1), full.argmax(axis=1), full.shape[1])
        return PointResults(rho, tip, err, speed, all_names[first], T, limit)

    def _rapid_rate(self, p: BlockPath, drho, dac: float, T_rapid: float) -> tuple[np.ndarray, float]:
        """A rapid slowed where it must: the rate (unit t per second) at each point and the block's duration (s).

        At each point the rate of the rapid feed (``1 / T_rapid``, the block
        at ``rapid_feed`` throughout), lowered where the fastest slider or a
        table axis would exceed its limit; each stretch between two points
        is run at the lower rate of its ends.
        """
        lim = self.limits
        with np.errstate(divide="ignore"):
            rate = np.minimum(lim.slider_speed_max / drho.max(axis=1), lim.table_speed_max / dac if dac else np.inf)
        rate = np.minimum(rate, 1.0 / T_rapid)
        if len(p) < 2:
            return rate, T_rapid
        return rate, float((np.diff(p.t) / np.minimum(rate[:-1], rate[1:])).sum())

    def _duration(self, p: BlockPath, drho_max: float, dac_max: float) -> tuple[float, float | None]:
        """The block's duration (s) and its feed limit (mm/min; deg/min for a table-only move)."""
        lim, b = self.limits, p.block
        if b.motion == "G4":
            return float(b.dwell_s or 0.0), None
        by_length = p.length_mm > 0.0
        amount = p.length_mm if by_length else p.turn_deg  # mm, or degrees of a table-only move
        if amount == 0.0:
            return 0.0, None
        # the shortest duration every limit allows (s) and the feed that reaches it
        t_min = max(drho_max / lim.slider_speed_max, dac_max / lim.table_speed_max)
        feed_limit = amount * 60.0 / t_min if t_min > 0.0 else None
        if b.motion in RAPID:  # at the rapid feed throughout (slowed where it must by _rapid_rate)
            return (amount / (lim.rapid_feed / 60.0) if by_length else amount / lim.table_speed_max), feed_limit
        return amount / (b.feed_mm_min / 60.0), feed_limit


def first_failure(results: PointResults) -> int | None:
    """Index of the block's first failing point, or None."""
    bad = np.flatnonzero(results.status != "ok")
    return int(bad[0]) if len(bad) else None


def finite_or_none(x: float) -> float | None:
    """A float, or None where not finite (JSON)."""
    x = float(x)
    return x if math.isfinite(x) else None
