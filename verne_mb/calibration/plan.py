"""Where to measure: feasible candidate poses and a D-optimal choice among them.

Candidates are stroke triples drawn uniformly in the stroke box (seeded) and
kept where the machine reaches them with every constraint (the full verdict,
:meth:`verne_mb.verdict.checker.Checker.check_batch`, the target holder
counted as a tool of ``tool_mm``). The plan maximises the D-criterion
``log det(V^T J^T J V)`` of the column-scaled identification Jacobian ``J``
(every target at each pose, the tracker frame's columns included), ``V`` the
identifiable directions of the whole candidate set: a greedy start, then
Fedorov exchanges (swap a plan pose for a candidate while the determinant
grows), each evaluated by the matrix determinant lemma.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from verne_mb.calibration import data, fit, measurement
from verne_mb.calibration.measurement import Frame
from verne_mb.exceptions import InputError

#: Exchange passes at most (each tries every plan pose against every candidate).
MAX_PASSES = 20


def candidate_blocks(machine, rho: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """The identification Jacobian per candidate pose (K, 3 T, 54), every target, frame columns included."""
    solved = measurement.solve_poses(machine, rho)
    T = len(targets)
    index = np.repeat(np.arange(len(rho)), T)
    tg = np.tile(targets, (len(rho), 1))
    Jm = measurement.jacobian(machine, solved, index, tg)
    Jf = measurement.frame_jacobian(Frame.identity(), measurement.positions(solved, index, tg))
    J = np.concatenate([Jm, Jf], axis=2)
    return J.reshape(len(rho), 3 * T, -1), solved.ok


def _logdet(M: np.ndarray) -> float:
    sign, value = np.linalg.slogdet(M)
    return value if sign > 0 else -np.inf


def _gains(X: np.ndarray, A: np.ndarray) -> np.ndarray:
    """The gain log det(A + X_k^T X_k) - log det(A) of every block X_k (K, m, r), A (r, r) positive definite.

    The matrix determinant lemma: ``det(A + X^T X) = det(A) det(I + X A^-1 X^T)``,
    with ``X A^-1 X^T = Z^T Z``, ``Z = L^-1 X^T`` (``A = L L^T``): one
    triangular solve for all candidates, then a small (m, m) determinant each.
    """
    K, m, r = X.shape
    L = np.linalg.cholesky(A)
    Z = scipy.linalg.solve_triangular(L, X.reshape(-1, r).T, lower=True, check_finite=False)
    Z = Z.T.reshape(K, m, r)
    G = Z @ Z.transpose(0, 2, 1)
    G[:, np.arange(m), np.arange(m)] += 1.0
    sign, value = np.linalg.slogdet(G)
    return np.where(sign > 0, value, -np.inf)


def d_optimal(blocks: np.ndarray, n: int, seed: int = 0) -> tuple[np.ndarray, float]:
    """Indices of ``n`` blocks (K, m, p) maximising log det of the information on the identifiable directions.

    Greedy forward selection, then Fedorov exchange passes (at most
    :data:`MAX_PASSES`: each plan pose in turn swapped for the candidate that
    most raises the determinant, when it does); every candidate's gain by
    the matrix determinant lemma (:func:`_gains`). Returns the indices and the final log det.
    """
    K = len(blocks)
    if n > K:
        raise InputError(f"asked for {n} poses, only {K} feasible candidates", parameter="poses", value=n)
    J = blocks.reshape(-1, blocks.shape[2])
    D = np.linalg.norm(J, axis=0)
    D = np.where(D > 0, D, 1.0)
    dec = fit.decompose(J)
    V = dec.V[:, : dec.rank]
    X = (blocks / D) @ V  # (K, m, r)
    r = X.shape[2]
    eps = 1e-9 * float((X * X).sum()) / K / r
    M = eps * np.eye(r)
    chosen: list[int] = []
    free = np.ones(K, dtype=bool)
    for _ in range(n):
        gain = _gains(X, M)
        gain[~free] = -np.inf
        k = int(np.argmax(gain))
        chosen.append(k)
        free[k] = False
        M = M + X[k].T @ X[k]
    M = M - eps * np.eye(r)
    best = _logdet(M)
    for _ in range(MAX_PASSES):
        improved = False
        for pos in range(n):
            i = chosen[pos]
            Mi = M - X[i].T @ X[i]
            try:
                gain = _gains(X, Mi + 1e-12 * np.trace(M) / r * np.eye(r))
            except np.linalg.LinAlgError:
                continue
            gain[~free] = -np.inf
            j = int(np.argmax(gain))
            trial = Mi + X[j].T @ X[j]
            value = _logdet(trial)
            if value > best + 1e-9 * abs(best):
                chosen[pos] = j
                free[i], free[j] = True, False
                M, best = trial, value
                improved = True
        if not improved:
            break
    return np.array(chosen), best


def indices(blocks_subset: np.ndarray) -> dict:
    """Observability indices and condition number of the column-scaled Jacobian of some blocks (n, m, p)."""
    J = blocks_subset.reshape(-1, blocks_subset.shape[2])
    dec = fit.decompose(J)
    s = dec.s[: dec.rank]
    return {
        "rank": int(dec.rank),
        "condition_number": float(s[0] / s[-1]),
        "observability": fit.observability(s, len(J)),
    }


@measurement.one_blas_thread
def make_plan(
    machine,
    *,
    poses: int = 30,
    targets: np.ndarray | None = None,
    candidates: int = 5000,
    tool_mm: float = 0.0,
    collisions: str = "coal",
    seed: int = 0,
) -> tuple[data.Rows, dict]:
    """The D-optimal plan of ``poses`` distinct feasible stroke triples and its figures.

    Args:
        machine: the model to plan on.
        poses: distinct stroke triples in the plan.
        targets: targets (T, 3), mm, platform frame (default one target at P).
        candidates: stroke triples drawn (the feasible ones are the candidates).
        tool_mm: the target holder's length, judged as a tool, mm.
        collisions: ``coal`` or ``paper``.
        seed: the draws' seed.

    Returns:
        (plan rows, summary): the summary holds ``candidates_drawn``,
        ``candidates_feasible``, ``plan`` and ``random`` (each ``rank``,
        ``condition_number``, ``observability``), ``log_det``.

    Raises:
        InputError: ``poses`` below 1 or above the feasible candidates; ``candidates`` below 1.
    """
    if poses < 1:
        raise InputError(f"expected at least 1 pose, got {poses}", parameter="poses", value=poses)
    if candidates < 1:
        raise InputError(f"expected at least 1 candidate, got {candidates}", parameter="candidates", value=candidates)
    targets = np.zeros((1, 3)) if targets is None else np.atleast_2d(np.asarray(targets, dtype=float))
    rho, _ = measurement.feasible_strokes(machine, candidates, tool_mm=tool_mm, collisions=collisions, seed=seed)
    blocks, ok = candidate_blocks(machine, rho, targets) if len(rho) else (np.zeros((0, 3, 54)), np.zeros(0, bool))
    rho, blocks = rho[ok], blocks[ok]
    chosen, logdet = d_optimal(blocks, poses, seed)
    rng = np.random.default_rng(seed + 1)
    random = rng.choice(len(rho), size=poses, replace=False)
    T = len(targets)
    plan = data.Rows(np.repeat(rho[chosen], T, axis=0), np.tile(targets, (poses, 1)))
    summary = {
        "candidates_drawn": int(candidates),
        "candidates_feasible": int(len(rho)),
        "poses": int(poses),
        "targets": targets.tolist(),
        "criterion": "D-optimal: log det of the information matrix of the column-scaled identification Jacobian on "
        "the identifiable directions of the candidate set (greedy start, Fedorov exchange)",
        "log_det": float(logdet),
        "plan": indices(blocks[chosen]),
        "random": indices(blocks[random]) | {"seed": int(seed + 1)},
    }
    return plan, summary
