"""Solving the centroidal box QP: :func:`box_qp` (primal-dual interior point), the frame-wise Schur elimination
that makes its linear algebra linear in frames (:class:`_FrameSchur`), and :func:`solve_centroidal`, which
transcribes and solves a :class:`~trajopt.dynamics.problem.CentroidalProblem` with the configured solver."""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from motionfix.arrays import read_only as _ro

from .._blas import single_threaded_blas
from .config import DynamicsConfig
from .problem import CentroidalProblem
from .transcription import _QP, transcribe

__all__ = ["box_qp", "solve_centroidal", "CentroidalSolution"]


@dataclass(frozen=True, eq=False)
class CentroidalSolution:
    """A solved centroidal QP.

    Attributes:
        com: (T, 3) optimised CoM, m.
        forces: (T, P, 3) contact forces, N (zero where no force may act).
        success: whether the QP solver reported success.
        solver_status: the solver's own status text.
        iterations: QP solver iterations.
        seconds: wall time of transcription and solve, s.
    """

    com: np.ndarray
    forces: np.ndarray
    success: bool
    solver_status: str
    iterations: int
    seconds: float


@dataclass(frozen=True, eq=False)
class _BlockGroup:
    """The F frames of :class:`_FrameSchur` with k force variables each, and their (k, k) force blocks of ``H``.

    Attributes:
        flat: (F, k, k) positions of the blocks' entries in the flattened (T, S, S) block array.
        blocks: (F, k, k) the blocks of ``H`` (without the diagonal ``d``).
        diagonal: (F, k) positions in ``x`` of each block's force variables (where ``d`` adds to the diagonal).
    """

    flat: np.ndarray
    blocks: np.ndarray
    diagonal: np.ndarray

    @classmethod
    def of(cls, block: np.ndarray, lam_pos: np.ndarray, frames: np.ndarray, slots: np.ndarray) -> "_BlockGroup":
        """The group of ``frames`` (F,) whose force variables sit in ``slots`` (F, k) of the (T, S, S) ``block``
        array (``lam_pos`` (T, S): each slot's position in ``x``)."""
        n_slots = block.shape[1]
        flat = (frames[:, None, None] * n_slots + slots[:, :, None]) * n_slots + slots[:, None, :]
        return cls(flat, block.ravel()[flat], lam_pos[frames[:, None], slots])

    def with_diagonal(self, d: np.ndarray) -> np.ndarray:
        """(F, k, k) the blocks of ``H + diag(d)`` (``d`` over all of ``x``)."""
        out = self.blocks.copy()
        k = out.shape[1]
        out.reshape(len(out), k * k)[:, ::k + 1] += d[self.diagonal]
        return out


class _FrameSchur:
    """Solves ``(H + diag(d)) x = r`` for the centroidal QP by eliminating each frame's forces.

    Without force smoothness, forces couple only to forces of their own frame (a dense block of at most ``4P``) and
    to the CoM of the frames within the derivative stencil; eliminating them leaves a banded system in the CoM
    (3T unknowns, half-bandwidth < 3 * window). Per factorisation: batched inverses of the force blocks (frames
    grouped by their number of force variables, so a frame with one point in contact inverts a 4 x 4 block, not a
    4P x 4P one; ``benchmarks/tuning_notes.md``) and one banded Cholesky, linear in frames.
    """

    def __init__(self, qp: "_QP", n_frames: int, n_points: int, reach: int = 3):
        self.h = qp.h.tocsr()
        h = qp.h.tocoo()
        n = h.shape[0]
        T = n_frames
        self.slots = 4 * n_points
        self.n_c = 3 * T
        width = min(2 * reach + 1, T)
        self.width = width
        kind_c = np.zeros(n, bool)
        frame = np.zeros(n, int)
        slot = np.zeros(n, int)
        ci = qp.index["com"]  # (T, 3)
        kind_c[ci.ravel()] = True
        frame[ci.ravel()] = np.repeat(np.arange(T), 3)
        slot[ci.ravel()] = np.tile(np.arange(3), T)
        li = qp.index["lambda"]  # (A, 4)
        if len(li):
            frame[li.ravel()] = np.repeat(qp.pairs[:, 0], 4)
            slot[li.ravel()] = (4 * qp.pairs[:, 1][:, None] + np.arange(4)).ravel()
        self.w0 = np.clip(np.arange(T) - reach, 0, T - width)  # first CoM frame of each frame's window
        self.lam_pos = np.full((T, self.slots), -1)
        if len(li):
            self.lam_pos[frame[li.ravel()], slot[li.ravel()]] = li.ravel()
        self.c_pos = ci.ravel()  # CoM unknown k (frame-major) -> position in x
        self.c_of = np.zeros(n, int)
        self.c_of[ci.ravel()] = np.arange(3 * T)
        i, j, v = h.row, h.col, h.data
        ll = ~kind_c[i] & ~kind_c[j]
        if np.any(frame[i[ll]] != frame[j[ll]]):
            raise ValueError("forces of different frames are coupled: no frame-wise elimination")
        self.block = np.zeros((T, self.slots, self.slots))
        np.add.at(self.block, (frame[i[ll]], slot[i[ll]], slot[j[ll]]), v[ll])
        lc = ~kind_c[i] & kind_c[j]
        off = self.c_of[j[lc]] - 3 * self.w0[frame[i[lc]]]
        if np.any((off < 0) | (off >= 3 * width)):
            raise ValueError("forces couple to CoM frames beyond the stencil window")
        self.couple = np.zeros((T, self.slots, 3 * width))
        np.add.at(self.couple, (frame[i[lc]], slot[i[lc]], off), v[lc])
        cc = kind_c[i] & kind_c[j]
        self.u = 3 * width - 1
        ci_, cj_ = self.c_of[i[cc]], self.c_of[j[cc]]
        if np.any(np.abs(ci_ - cj_) > self.u):
            raise ValueError("CoM coupling wider than the band")
        up = ci_ <= cj_
        self.band = np.zeros((self.u + 1, self.n_c))
        np.add.at(self.band, (self.u + ci_[up] - cj_[up], cj_[up]), v[cc][up])
        # scatter map of each frame's (3W, 3W) Schur block into the upper band
        a = 3 * self.w0[:, None, None] + np.arange(3 * width)[None, :, None]
        b = 3 * self.w0[:, None, None] + np.arange(3 * width)[None, None, :]
        a, b = np.broadcast_arrays(a, b)
        self.upper = a <= b
        self.band_flat = ((self.u + a - b) * self.n_c + b)[self.upper]
        self.missing = self.lam_pos < 0
        # frames grouped by their number of force variables, each frame's own ones first: a frame's block is theirs
        # and the identity on its empty slots, so only the (k, k) blocks of force variables are inverted
        count = (~self.missing).sum(axis=1)
        first = np.argsort(self.missing, axis=1, kind="stable")
        self.groups = [_BlockGroup.of(self.block, self.lam_pos, np.flatnonzero(count == k), first[count == k, :k])
                       for k in np.unique(count[count > 0])]
        # the inverse of an all-empty block is the identity: every factorisation starts from it
        self.identity = np.broadcast_to(np.eye(self.slots), self.block.shape).copy()

    def factor(self, d: np.ndarray):
        """A solver ``r -> x`` of ``(H + diag(d)) x = r`` (``ValueError`` for a non-finite ``d``)."""
        from scipy.linalg import cho_solve_banded, cholesky_banded

        if not np.all(np.isfinite(d)):
            raise ValueError("non-finite diagonal")
        inv = self.identity.copy()
        for group in self.groups:
            inv.ravel()[group.flat] = np.linalg.inv(group.with_diagonal(d))
        ig = inv @ self.couple  # (T, S, 3W)
        schur = np.swapaxes(self.couple, 1, 2) @ ig
        band = self.band.copy()
        band[self.u] += d[self.c_pos]
        band.ravel()[:] -= np.bincount(self.band_flat, weights=schur[self.upper], minlength=band.size)
        chol = cholesky_banded(band, check_finite=False)
        window = 3 * self.w0[:, None] + np.arange(3 * self.width)[None]  # (T, 3W) CoM unknowns per frame

        ok = ~self.missing

        def eliminated(r: np.ndarray) -> np.ndarray:
            rl = np.where(self.missing, 0.0, r[np.maximum(self.lam_pos, 0)])  # (T, S)
            y = (np.swapaxes(ig, 1, 2) @ rl[..., None])[..., 0]  # G^T B^-1 r_l, (T, 3W)
            rc = r[self.c_pos] - np.bincount(window.ravel(), weights=y.ravel(), minlength=self.n_c)
            xc = cho_solve_banded((chol, False), rc, check_finite=False)
            xl = (inv @ (rl - (self.couple @ xc[window][..., None])[..., 0])[..., None])[..., 0]
            x = np.empty_like(r)
            x[self.c_pos] = xc
            x[self.lam_pos[ok]] = xl[ok]
            return x

        def solve(r: np.ndarray) -> np.ndarray:
            # the elimination loses digits to the force blocks' conditioning: a step of iterative refinement against
            # the full matrix recovers them (one step is enough: benchmarks/tuning_notes.md)
            x = eliminated(r)
            return x + eliminated(r - (self.h @ x + d * x))

        return solve


def box_qp(h, g: np.ndarray, lb: np.ndarray, ub: np.ndarray, *, max_iter: int = 60, tol: float = 1e-9,
           deadline: float | None = None, factor=None) -> tuple[np.ndarray, str, int]:
    """Solve ``min 1/2 x'Hx + g'x`` s.t. ``lb <= x <= ub`` (H sparse positive definite; infinite bounds allowed) by a
    primal-dual interior-point method with Mehrotra's predictor-corrector; each step factorises the sparse
    ``H + diag`` once (SuperLU in the given variable order: pass a banded H), so the cost is linear in frames.

    ``factor``, if given, replaces the sparse factorisation: ``factor(d)`` returns a solver of ``(H + diag(d)) x = r``.
    Returns ``(x, status, iterations)`` with status ``"solved"``, ``"iteration_limit"``, ``"time_limit"`` or
    ``"failed"`` (a singular or non-finite system; ``x`` is the last iterate).
    """
    import scipy.sparse as sp
    from scipy.sparse.linalg import splu

    h = sp.csc_matrix(h)
    has_l, has_u = np.isfinite(lb), np.isfinite(ub)
    lo = np.where(has_l, lb, 0.0)
    hi = np.where(has_u, ub, 0.0)
    # a strictly interior start
    x = np.where(has_l & has_u, 0.5 * (lo + hi), np.where(has_l, lo + 1.0, np.where(has_u, hi - 1.0, 0.0)))
    span = np.where(has_l & has_u, hi - lo, np.inf)
    x = np.where(has_l & has_u & (span <= 0), lo, x)
    zl = np.where(has_l, 1.0, 0.0)
    zu = np.where(has_u, 1.0, 0.0)
    n_bounds = max(int(has_l.sum() + has_u.sum()), 1)
    scale = max(1.0, float(np.abs(g).max(initial=0.0)))
    status = "iteration_limit"
    it = 0
    # the slacks are iterated themselves, not recomputed as x - lo: near a bound that difference rounds to zero
    sl = np.where(has_l, x - lo, 1.0)
    su = np.where(has_u, hi - x, 1.0)
    for it in range(1, max_iter + 1):
        rd = h @ x + g - zl + zu
        mu = float((sl * zl)[has_l].sum() + (su * zu)[has_u].sum()) / n_bounds
        if np.abs(rd).max() <= tol * scale and mu <= tol:
            status = "solved"
            it -= 1
            break
        if deadline is not None and time.perf_counter() > deadline:
            status = "time_limit"
            break
        dl = np.divide(zl, sl, out=np.zeros(len(x)), where=has_l)
        du = np.divide(zu, su, out=np.zeros(len(x)), where=has_u)
        lin = None
        if factor is not None:
            try:
                lin = factor(dl + du)
            except (np.linalg.LinAlgError, ValueError):  # the elimination lost definiteness to rounding
                lin = None
        if lin is None:
            diag = dl + du
            if not np.all(np.isfinite(diag)):
                status = "failed"
                break
            try:
                lin = splu((h + sp.diags(diag)).tocsc(), permc_spec="NATURAL", options={"SymmetricMode": True}).solve
            except RuntimeError:  # singular
                status = "failed"
                break

        def direction(rcl, rcu):
            rhs = -rd - np.where(has_l, rcl / sl, 0.0) + np.where(has_u, rcu / su, 0.0)
            dx = lin(rhs)
            dzl = np.where(has_l, -(rcl + zl * dx) / sl, 0.0)
            dzu = np.where(has_u, -(rcu - zu * dx) / su, 0.0)
            return dx, dzl, dzu

        def max_step(dx, dzl, dzu):
            alpha = 1.0
            for v, dv, m in ((sl, dx, has_l), (su, -dx, has_u), (zl, dzl, has_l), (zu, dzu, has_u)):
                neg = m & (dv < 0)
                if neg.any():
                    alpha = min(alpha, float((-v[neg] / dv[neg]).min()))
            return alpha

        # predictor (affine scaling), then the corrector aimed at sigma * mu
        dx, dzl, dzu = direction(np.where(has_l, sl * zl, 0.0), np.where(has_u, su * zu, 0.0))
        a = max_step(dx, dzl, dzu)
        mu_aff = float(((sl + a * dx) * (zl + a * dzl))[has_l].sum()
                       + ((su - a * dx) * (zu + a * dzu))[has_u].sum()) / n_bounds
        sigma = (mu_aff / max(mu, 1e-300)) ** 3
        rcl = np.where(has_l, sl * zl + dx * dzl - sigma * mu, 0.0)
        rcu = np.where(has_u, su * zu - dx * dzu - sigma * mu, 0.0)
        dx, dzl, dzu = direction(rcl, rcu)
        a = min(1.0, 0.995 * max_step(dx, dzl, dzu))
        x = x + a * dx
        sl = np.where(has_l, sl + a * dx, 1.0)
        su = np.where(has_u, su - a * dx, 1.0)
        zl = zl + a * dzl
        zu = zu + a * dzu
    # (x and its slacks may part by rounding: the bounds hold exactly all the same)
    x = np.where(has_l, np.maximum(x, lo), x)
    x = np.where(has_u, np.minimum(x, hi), x)
    return x, status, it


#: the interior-point QP's tolerance (scaled dual residual and complementarity; ``benchmarks/tuning_notes.md``)
_QP_TOLERANCE = 1e-7


def solve_centroidal(problem: CentroidalProblem, config: DynamicsConfig = DynamicsConfig(),
                     time_limit: float | None = None) -> CentroidalSolution:
    """Transcribe ``problem`` (:func:`transcribe`) and solve it with ``config.solver`` (:data:`QP_SOLVERS`).

    ``time_limit`` (s, from now; ``None``: none) bounds the interior-point solve; ``config.max_qp_iterations`` its
    iterations (at most 200 for ``"ipm"``, whose frame-wise Schur elimination falls back to a sparse factorisation
    where force smoothness couples frames, or where its rounding stalls the solve).

    Returns:
        :class:`CentroidalSolution`; ``success`` false (with the solver's status) where the solver did not finish.

    Raises:
        RuntimeError: a CasADi plugin error (``"osqp"``, ``"piqp"``).
    """
    t0 = time.perf_counter()
    qp = transcribe(problem, config)
    if config.solver == "ipm":
        deadline = None if time_limit is None else t0 + float(time_limit)
        try:
            factor = _FrameSchur(qp, problem.n_frames, problem.points.shape[1]).factor
        except ValueError:  # force smoothness couples frames: general sparse factorisation
            factor = None
        max_iter = min(int(config.max_qp_iterations), 200)
        with single_threaded_blas():
            x, status, iters = box_qp(qp.h, qp.g, qp.lbx, qp.ubx, max_iter=max_iter, deadline=deadline, factor=factor,
                                      tol=_QP_TOLERANCE)
            if status == "iteration_limit" and factor is not None:  # the elimination's rounding stalled it
                x, status, more = box_qp(qp.h, qp.g, qp.lbx, qp.ubx, max_iter=max_iter, deadline=deadline,
                                         tol=_QP_TOLERANCE)
                iters += more
        return _solution(problem, qp, x, status == "solved", status, iters, t0)
    import casadi as ca

    n = qp.h.shape[0]
    h = qp.h
    h_sp = ca.Sparsity(n, n, h.indptr.tolist(), h.indices.tolist())
    a_sp = ca.Sparsity(0, n)
    opts: dict = {"error_on_fail": False}
    if config.solver == "osqp":
        opts["osqp"] = {"verbose": False, "eps_abs": 1e-7, "eps_rel": 1e-7, "max_iter": int(config.max_qp_iterations),
                        "polish": True, "scaled_termination": False}
    elif config.solver == "piqp":
        opts["piqp"] = {"max_iter": int(config.max_qp_iterations)}
    solver = ca.conic("centroidal", config.solver, {"h": h_sp, "a": a_sp}, opts)
    lbx, ubx = qp.lbx, qp.ubx
    x0 = np.zeros(n)
    x0[qp.index["com"]] = problem.com_reference
    sol = solver(h=ca.DM(h_sp, h.data), g=qp.g, lbx=lbx, ubx=ubx, x0=x0, lba=ca.DM(0, 1), uba=ca.DM(0, 1))
    stats = solver.stats()
    x = np.asarray(sol["x"]).ravel()
    ok = bool(stats.get("success", False))
    status = str(stats.get("return_status", stats.get("unified_return_status", "")))
    iters = int(stats.get("iter_count", stats.get("n_iter", 0)) or 0)
    return _solution(problem, qp, x, ok, status, iters, t0)


def _solution(problem: CentroidalProblem, qp: _QP, x: np.ndarray, ok: bool, status: str, iters: int,
              t0: float) -> CentroidalSolution:
    """The :class:`CentroidalSolution` of the QP's solution ``x``: its CoM, and the pyramid weights (clipped at 0)
    times the edges as forces in N at every allowed (frame, point) pair (zero elsewhere)."""
    com = x[qp.index["com"]]
    lam = np.maximum(x[qp.index["lambda"]], 0.0)
    forces = np.zeros(problem.points.shape)
    if len(qp.pairs):
        forces[qp.pairs[:, 0], qp.pairs[:, 1]] = np.einsum("ae,aei->ai", lam, qp.edges) * problem.weight
    ok = ok and bool(np.all(np.isfinite(x)))
    return CentroidalSolution(_ro(com), _ro(forces), ok, status, iters, time.perf_counter() - t0)
