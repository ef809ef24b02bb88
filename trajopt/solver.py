"""Transcription and solution of a :class:`~trajopt.problem.Problem`: Levenberg-Marquardt on a banded system.

Every term of a problem is a residual on *feature rows* of the per-frame stage function
(:func:`trajopt.symbolic.stage_function`) combined over a few consecutive frames by a fixed stencil (``(1,)``: one
frame; ``(1, -2, 1)``: acceleration; ``(-1, 1)``: a stance point's motion between frames). Because a residual row
only ever involves one feature row, the Gauss-Newton matrix of all terms together is

    H[s, s + d] = F_s^T diag(q_d[s]) F_{s+d},    d = 0 .. K - 1,

with ``F_s`` the (m, n) feature Jacobian of frame ``s`` from CasADi and ``q_d`` (T, m) weights accumulated from the
stencils. ``H`` is block-banded (half bandwidth ``K n - 1`` in frame-major order) and is factorised with LAPACK's
banded Cholesky (:mod:`trajopt.banded`: on two cores, its two halves side by side), so every iteration costs time
linear in the number of frames.

Equality constraints are handled by the method of multipliers (augmented Lagrangian): each is a quadratic penalty of
weight ``mu`` shifted by its multiplier, and the multipliers are updated between Gauss-Newton steps (once the
objective's relative decrease is below ``multiplier_tolerance``) until the largest violation is below the problem's
tolerance. Inequalities (no penetration, joint limits) are stiff one-sided penalties ``W s(v)^2`` with ``s`` a
Huber-smoothed hinge (zero where satisfied, so satisfied constraints exert no force); their violations must end below
the problem's ``inequality_tolerance``. Robust (Huber) terms are
re-weighted at every iteration (IRLS).

Iterations are cheap where the matrix hardly changes: near a solution, and after a multiplier update, a *chord step*
reuses the last factorisation with the new gradient (kept only when it buys a fair share of its first-order promise);
a rejected step is first shortened along its direction before the damping grows; the factorisation runs in single
precision, and a step the merit rejects is refined once in double precision before it is shortened. Only fresh steps
may end the solve.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from motionfix.threads import cores, split_frames

from .banded import BandedMatrix
from .problem import Problem, Term
from .symbolic import evaluate_stages_buffered

__all__ = ["SolverOptions", "SolveReport", "solve"]



@dataclass(frozen=True)
class SolverOptions:
    """Levenberg-Marquardt / augmented-Lagrangian settings.

    Attributes:
        max_iterations: Gauss-Newton iterations in total (fresh factorisations and chord steps).
        tolerance: relative decrease of the objective below which the problem counts as solved.
        multiplier_tolerance: relative decrease below which the multipliers are updated.
        step_tolerance: largest scaled step (step / variable scale) below which it counts as solved.
        damping: initial Levenberg-Marquardt damping (relative to the diagonal of H).
        damping_decrease: smallest factor on the damping after a step that did as well as its model predicted
            (Nielsen's rule ``max(damping_decrease, 1 - (2 gain - 1)^3)``).
        min_damping: the damping never falls below this after a good step (a too-confident Gauss-Newton step on
            a nonlinear problem is rejected, and every rejection costs a factorisation).
        damping_reset: the damping is capped to this after a multiplier update or a penalty stiffening: the problem
            changed, and a damping that grew on the nearly solved previous one would only slow the next steps.
        float32_products: form the Gauss-Newton matrix's products ``F^T diag(q) F`` in single precision (about
            twice as fast; entries within ~1e-7 of the largest). The matrix only shapes the step: the gradient, the
            merit that accepts or rejects a step and the convergence tests stay in double precision.
        float32_factorization: factorise ``H + D`` in single precision (about twice as fast as double); a step the
            merit rejects is refined once with a double-precision residual before it is shortened (an accepted one
            needs no refinement: on the bench clips it changed a step by under 1 % and the solves' outcomes not).
        penalty_growth: factor on a constraint's penalty weight when its violation did not shrink enough.
        max_penalty_growths: cap on how often a penalty may grow.
        backtrack: step lengths tried along a rejected Levenberg-Marquardt direction before the damping grows and
            the matrix is factorised again (each costs one evaluation, not a factorisation).
        reuse: how many consecutive steps may reuse the last factorisation with a fresh gradient (chord steps:
            near a solution, and after a multiplier update, the matrix hardly changes).
        reuse_below: chord steps are tried only once the last relative decrease of the merit is below this.
        reuse_gain: a chord step is kept when it buys at least this share of its first-order promise ``-g.dx``.
        threads: threads for the Gauss-Newton matrix (1 or 2, at most the machine's CPU count). With 2 the
            products are split over frames (the same result) and the banded Cholesky at a separator in the middle
            (:mod:`trajopt.banded`; the same solution to rounding), each half on its own core: numpy's matrix
            products and LAPACK called through ``ctypes`` release the GIL. The CasADi evaluations stay on one.
        verbose: print one line per iteration (objective, relative decrease, step, damping) and multiplier updates.
    """

    max_iterations: int = 30
    tolerance: float = 3e-3
    multiplier_tolerance: float = 1e-2
    step_tolerance: float = 1e-4
    damping: float = 1e-6
    damping_decrease: float = 0.1
    damping_reset: float = 1e-3
    min_damping: float = 1e-6
    float32_products: bool = True
    float32_factorization: bool = True
    penalty_growth: float = 10.0
    max_penalty_growths: int = 4
    backtrack: tuple[float, ...] = (0.5, 0.25, 0.1, 0.03, 0.01)
    reuse: int = 8
    reuse_below: float = 0.05
    reuse_gain: float = 0.25
    threads: int = 2
    verbose: bool = False


@dataclass
class SolveReport:
    """What :func:`solve` did.

    Attributes:
        x: (T, n) corrections at the solution.
        status: ``"converged"``, ``"iteration_limit"`` or ``"failed"``.
        iterations: Gauss-Newton iterations.
        seconds: wall time.
        objective: term name -> value (sum of weighted squared residuals, robust where the term is robust; for
            constraints, the squared violation times the penalty weight).
        violations: constraint term name -> largest violation (in the term's units, m or rad).
        message: a short explanation of the status.
        factorizations: banded Cholesky factorizations (the other iterations reused the previous one).
        evaluations: evaluations of the stage Jacobians (trial points are evaluated without them).
    """

    x: np.ndarray
    status: str
    iterations: int
    seconds: float
    objective: dict = field(default_factory=dict)
    violations: dict = field(default_factory=dict)
    message: str = ""
    factorizations: int = 0
    evaluations: int = 0


def _term_values(term: Term, feats: np.ndarray) -> np.ndarray:
    """(T', k) stencil values of a term's rows minus its target."""
    k = len(term.stencil)
    n_out = feats.shape[0] - k + 1
    sel = feats[:, term.index]
    v = None
    for a, c in enumerate(term.stencil):  # (unit coefficients without a product: the same sums, fewer temporaries)
        if c == 0.0:
            continue
        part = sel[a:a + n_out]
        if v is None:
            v = np.array(part) if c == 1.0 else c * part
        elif c == 1.0:
            v += part
        elif c == -1.0:
            v -= part
        else:
            v += c * part
    if v is None:
        v = np.zeros((n_out, sel.shape[1]))
    v -= term.target
    return v


def _robust_weights(term: Term, v: np.ndarray, w: np.ndarray) -> np.ndarray:
    """IRLS weights of a Huber term: per group of ``term.group`` rows, ``w * min(1, k / |r|)``."""
    if term.huber is None:
        return w
    t, k = v.shape
    g = term.group
    r2 = w * v
    r2 *= v
    norm = np.sqrt(r2.reshape(t, k // g, g).sum(-1))
    scale = np.where(norm > term.huber, term.huber / np.maximum(norm, 1e-300), 1.0)
    return w * np.repeat(scale, g, axis=1)


def _hinge_value(term: Term, v: np.ndarray) -> np.ndarray:
    """C1 one-sided penalty of an inequality ``v >= 0``: ``s(v) = 0`` for ``v >= 0``, ``v^2 / (2 eps)`` for
    ``-eps <= v < 0`` and ``-v - eps / 2`` below (a Huber-smoothed hinge of width ``eps``). Few temporaries: these
    arrays are the solver's largest, and each temporary of theirs costs an allocation and its page faults."""
    eps = term.softness
    neg = np.minimum(v, 0.0)  # 0 where satisfied: there both branches below give 0
    s = neg * neg
    s /= 2.0 * eps
    deep = neg < -eps
    if deep.any():
        s[deep] = -neg[deep] - 0.5 * eps
    return s


def _hinge(term: Term, v: np.ndarray):
    """:func:`_hinge_value` and its derivative ``s'(v)``: 0, ``v / eps``, -1 on the three pieces."""
    eps = term.softness
    ds = np.minimum(v, 0.0)
    ds /= eps
    np.maximum(ds, -1.0, out=ds)
    return _hinge_value(term, v), ds


def _inequality_linearization(term: Term, v: np.ndarray):
    """Gauss-Newton weights and residual offsets of the penalty ``sum W s(v)^2``: ``W s'^2`` and ``s / s'``."""
    s, ds = _hinge(term, v)
    offset = np.divide(s, ds, out=np.zeros_like(s), where=ds != 0.0)
    weight = term.weight * ds
    weight *= ds
    return weight, offset


def _term_cost(term: Term, v: np.ndarray) -> float:
    w = term.weight
    if term.kind == "inequality":
        s = _hinge_value(term, v)
        return float(np.vdot(w * s, s))
    if term.huber is None:
        return float(np.vdot(w * v, v))
    t, k = v.shape
    g = term.group
    r2 = w * v
    r2 *= v
    norm = np.sqrt(r2.reshape(t, k // g, g).sum(-1))
    h = term.huber
    return float(np.sum(np.where(norm <= h, norm ** 2, 2 * h * norm - h * h)))


class _Constraint:
    """Multiplier state of one constraint term."""

    def __init__(self, term: Term):
        self.term = term
        self.lam = np.zeros_like(term.target)
        self.mu = term.weight.copy()
        self.growths = 0
        self.last_violation = np.inf

    def violation(self, v: np.ndarray) -> np.ndarray:
        """(T', k) violations, zero where the constraint is switched off (zero weight)."""
        on = self.term.weight > 0
        if self.term.kind == "equality":
            return np.where(on, np.abs(v), 0.0)
        return np.where(on, np.maximum(0.0, -v), 0.0)

    def linearization(self, v: np.ndarray):
        """Effective weights and residual offsets ``(W, e)`` so that the AL term is ``sum W (e + dv)^2``."""
        mu = self.mu
        if self.term.kind == "equality":
            return mu, v + self.lam / np.maximum(mu, 1e-300)
        active = (self.lam - mu * v) > 0
        return np.where(active, mu, 0.0), v - self.lam / np.maximum(mu, 1e-300)

    def value(self, v: np.ndarray) -> float:
        mu = np.maximum(self.mu, 1e-300)
        if self.term.kind == "equality":
            return float(np.sum(self.lam * v + 0.5 * mu * v * v))
        s = np.maximum(0.0, self.lam - mu * v)
        return float(np.sum((s * s - self.lam * self.lam) / (2 * mu)))

    def update(self, v: np.ndarray, tolerance: float, options: SolverOptions):
        if self.term.kind == "equality":
            self.lam = self.lam + self.mu * v
        else:
            self.lam = np.maximum(0.0, self.lam - self.mu * v)
        viol = float(self.violation(v).max()) if v.size else 0.0
        if viol > 10 * tolerance and viol > 0.5 * self.last_violation and self.growths < options.max_penalty_growths:
            self.mu = self.mu * options.penalty_growth
            self.growths += 1
        self.last_violation = viol
        return viol


def _row_span(rows: np.ndarray) -> slice:
    return slice(int(rows.min()), int(rows.max()) + 1) if rows.size else slice(0, 0)


class _Structure:
    """Which feature rows each Hessian band needs, fixed for a problem: the variables' own rows (identity Jacobian,
    added analytically), the rows coupled across frames (a contiguous span in the feature layout), the rest; and the
    compiled products on the Jacobian's sparsity (:mod:`trajopt.kernels`) over the same rows, where there are."""

    def __init__(self, problem: Problem):
        from .kernels import band_products

        fl = problem.features
        self.x = fl.slices["x"]
        n = problem.variables.size
        used = np.unique(np.concatenate([t.rows for t in problem.terms])) if problem.terms else np.zeros(0, int)
        self.other = _row_span(used[used >= n])
        coupled = [t.rows for t in problem.terms if len(t.stencil) > 1]
        coupled_rows = np.unique(np.concatenate(coupled)) if coupled else np.zeros(0, int)
        self.coupled = _row_span(coupled_rows)
        identity = self.x == slice(0, n)  # the kernel adds band 0's weights of rows 0 .. n - 1 to the diagonal
        self.kernel = band_products(problem.stage.jacobian_pattern, np.union1d(used[used >= n], coupled_rows),
                                    n) if identity else None


def _accumulate(problem: Problem, t: int, m: int, costs, constraints, with_weights: bool = True):
    """Per feature row: ``h`` (T, m), the sum of ``c_a W e`` over the residuals that touch it, and (if
    ``with_weights``) the stencil-combined weights ``q`` (K, T, m) of the Gauss-Newton products."""
    kmax = problem.bandwidth
    q = np.zeros((kmax, t, m)) if with_weights else None
    h = np.zeros((t, m))
    for term, (w, e) in list(costs) + list(constraints):
        st = term.stencil
        n_out = w.shape[0]
        we = w * e
        for a, ca_ in enumerate(st):
            if ca_ == 0.0:
                continue
            _add_scaled(h, (slice(a, a + n_out), term.index), ca_, we)
            if not with_weights:
                continue
            for b in range(a, len(st)):
                cb = st[b]
                if cb == 0.0:
                    continue
                _add_scaled(q[b - a], (slice(a, a + n_out), term.index), ca_ * cb, w)
    return h, q


def _add_scaled(out: np.ndarray, key, c: float, a: np.ndarray) -> None:
    """``out[key] += c * a``, without the temporary ``c * a`` for the stencils' unit coefficients (the same
    values)."""
    if c == 1.0:
        out[key] += a
    elif c == -1.0:
        out[key] -= a
    else:
        out[key] += c * a


def _gradient(h: np.ndarray, jac: np.ndarray) -> np.ndarray:
    """(T, n) half-gradient of the merit, ``sum_rows h J``."""
    return np.matmul(h[:, None, :], jac)[:, 0, :]


def _band_products(jac: np.ndarray, q: np.ndarray, structure: _Structure, dt, lo: int, hi: int, blocks) -> None:
    """Frames ``lo:hi`` of the blocks ``H_d[s] = F_s^T diag(q_d[s]) F_{s + d}`` into ``blocks``, formed in ``dt`` from
    the Jacobian ``jac`` (T, m, n) and the weights ``q`` (K, T, m): band 0 over the rows other than the variables'
    own (identity rows: their weights are added to the diagonal), the farther bands over the coupled rows."""
    t = jac.shape[0]
    so, sc, sx = structure.other, structure.coupled, structure.x
    top = min(t, hi + len(blocks) - 1)  # the farther bands reach K - 1 frames beyond hi
    j0 = jac[lo:top, so].astype(dt)
    inside = so.start <= sc.start and sc.stop <= so.stop
    jc = j0[:, sc.start - so.start:sc.stop - so.start] if inside else jac[lo:top, sc].astype(dt)
    j = j0[:hi - lo]
    band0 = blocks[0][lo:hi]
    np.matmul((j * q[0, lo:hi, so, None].astype(dt)).transpose(0, 2, 1), j, out=band0)
    own = np.arange(jac.shape[2])
    band0[:, own, own] += q[0, lo:hi, sx]
    for d in range(1, len(blocks)):
        end = min(hi, t - d)
        if end > lo:
            qd = q[d, lo:end, sc, None].astype(dt)
            np.matmul((jc[:end - lo] * qd).transpose(0, 2, 1), jc[d:end - lo + d], out=blocks[d][lo:end])


def _assemble(problem: Problem, structure: _Structure, feats, jac, costs, constraints, dt=np.float64,
              threads: int = 1):
    """Gradient (T, n) and banded Gauss-Newton blocks H_d (T - d, n, n), d < K, in ``dt`` (the products
    ``F^T diag(q) F`` are formed in it: in single precision by the compiled kernel where there is one, else with
    numpy; with ``threads`` = 2 the frames are split between this thread and a worker, with the same result)."""
    t, m = feats.shape
    n = jac.shape[2]
    h, q = _accumulate(problem, t, m, costs, constraints)
    blocks = [np.empty((t - d, n, n), dt) for d in range(problem.bandwidth)]
    compiled = (structure.kernel is not None and np.dtype(dt) == np.float32 and jac.dtype == np.float64
                and jac.flags.c_contiguous)
    grad = np.empty((t, n)) if compiled else None

    def frames(lo: int, hi: int) -> None:  # the products (and, compiled, the gradient) of frames lo:hi
        if compiled:
            structure.kernel(jac, q, h, lo, hi, blocks, grad)
        else:
            _band_products(jac, q, structure, dt, lo, hi, blocks)

    if threads > 1:
        split_frames(frames, t)
    else:
        frames(0, t)
    return (_gradient(h, jac) if grad is None else grad), blocks


def _band_matvec(blocks, v: np.ndarray, threads: int = 1) -> np.ndarray:
    """``H v`` for the symmetric block-banded ``H`` given by its blocks H_d (T - d, n, n) and ``v`` (T, n), computed
    in ``v``'s precision (compiled for float32 blocks and a float64 ``v`` where the kernels are, see
    :func:`trajopt.kernels.band_matvec`; with ``threads`` = 2 on two halves of the frames side by side, with the same
    result)."""
    from .kernels import band_matvec

    t = v.shape[0]
    y = np.empty_like(v)
    # compiled, in double precision: a call over no frames checks that the kernel is there and takes these arrays
    if band_matvec(blocks, v, 0, 0, y):
        if threads > 1:
            split_frames(lambda lo, hi: band_matvec(blocks, v, lo, hi, y), t)
        else:
            band_matvec(blocks, v, 0, t, y)
        return y

    def rows(lo: int, hi: int) -> None:  # y[lo:hi], each row's terms added in the same order for any split
        out = np.matmul(blocks[0][lo:hi].astype(v.dtype), v[lo:hi, :, None])[:, :, 0]
        for d, hd in enumerate(blocks[1:], 1):
            a, b = lo, min(hi, t - d)  # H[s, s + d] v[s + d]
            if b > a:
                out[a - lo:b - lo] += np.matmul(hd[a:b].astype(v.dtype), v[a + d:b + d, :, None])[:, :, 0]
            a, b = max(lo, d), hi  # H[s - d, s]^T v[s - d]
            if b > a:
                out[a - lo:b - lo] += np.matmul(hd[a - d:b - d].astype(v.dtype).transpose(0, 2, 1),
                                                v[a - d:b - d, :, None])[:, :, 0]
        y[lo:hi] = out

    if threads > 1:
        split_frames(rows, t)
    else:
        rows(0, t)
    return y


def _inequality_violation(term: Term, v: np.ndarray) -> float:
    on = term.weight > 0
    return float(np.max(np.where(on, np.maximum(0.0, -v), 0.0))) if v.size else 0.0


def _inequality_ok(problem: Problem, feats: np.ndarray, values=_term_values) -> bool:
    """All inequality terms (as specified: stiffened copies share their rows and targets) within tolerance
    (``values``: a term's values at ``feats``, :func:`_term_values` or a memo of it)."""
    return all(_inequality_violation(tm, values(tm, feats)) <= problem.inequality_tolerance
               for tm in problem.terms if tm.kind == "inequality")


def solve(problem: Problem, options: SolverOptions = SolverOptions(), x0: np.ndarray | None = None) -> SolveReport:
    """Minimise the problem's costs subject to its constraints, starting from ``x0`` (default: no correction)."""
    from scipy.linalg import LinAlgError

    start = time.perf_counter()
    t, n = problem.n_frames, problem.variables.size
    x = np.zeros((t, n)) if x0 is None else np.array(x0, float, copy=True)
    cost_terms = [tm for tm in problem.terms if tm.kind != "equality"]
    cons = [_Constraint(tm) for tm in problem.terms if tm.kind == "equality"]
    structure = _Structure(problem)
    scales = np.tile(problem.variables.scales, t)
    evaluator = evaluate_stages_buffered(problem.stage, t)
    product_dtype = np.float32 if options.float32_products else np.float64
    threads = max(1, min(int(options.threads), cores()))
    factor_dtype = np.float32 if options.float32_factorization else np.float64

    evaluations = 0

    def evaluate(xv, jacobian=True):
        nonlocal evaluations
        evaluations += jacobian
        return evaluator(xv, problem.poses, problem.globals, jacobian)

    memo: dict[int, tuple[np.ndarray, dict]] = {}

    def values(tm: Term, feats: np.ndarray) -> np.ndarray:
        """:func:`_term_values`, once per term and features array (the merit, the linearisation and the convergence
        tests ask for the same ones; kept for the current point and the last trial point), read-only."""
        held = memo.get(id(feats))
        if held is None or held[0] is not feats:
            if len(memo) >= 2:
                memo.pop(next(iter(memo)))
            held = memo[id(feats)] = (feats, {})
        key = (id(tm.rows), id(tm.target), tm.stencil)
        v = held[1].get(key)
        if v is None:
            v = held[1][key] = _term_values(tm, feats)
            v.flags.writeable = False
        return v

    def merit(feats) -> float:
        total = sum(_term_cost(tm, values(tm, feats)) for tm in cost_terms)
        return total + sum(2.0 * c.value(values(c.term, feats)) for c in cons)

    def linearize(feats):
        costs = []
        for tm in cost_terms:
            v = values(tm, feats)
            if tm.kind == "inequality":
                costs.append((tm, _inequality_linearization(tm, v)))
            else:
                costs.append((tm, (_robust_weights(tm, v, tm.weight), v)))
        return costs, [(c.term, c.linearization(values(c.term, feats))) for c in cons]

    feats, jt = evaluate(x)
    cur = merit(feats)
    damping, nu = options.damping, 2.0
    ineq_growths = 0
    factor = None  # the last banded Cholesky factor of H + D, reused while its steps keep paying off
    factor_age = 0
    factorizations = 0
    last_rel = np.inf
    status, message = "iteration_limit", f"no convergence within {options.max_iterations} iterations"
    it = 0
    while it < options.max_iterations:
        it += 1
        if jt is None:  # trial points are evaluated without Jacobians: the accepted one gets its own when it is needed
            feats, jt = evaluate(x)
        costs, lin = linearize(feats)
        fresh = True
        accepted = False
        if factor is not None and factor_age < options.reuse and last_rel < options.reuse_below:
            # a step with the previous factorization (a chord step): only the gradient is new. It is taken when it
            # buys a fair share of what its first-order model promises; otherwise a fresh factorization follows.
            h, _ = _accumulate(problem, t, feats.shape[1], costs, lin, with_weights=False)
            g = _gradient(h, jt).reshape(-1)
            dxv = -factor.solve(g)
            promised = float(-g @ dxv)
            if promised > 0:
                x_new = x + dxv.reshape(t, n)
                f_new, jt_new = evaluate(x_new, jacobian=False), None
                new = merit(f_new)
                if np.isfinite(new) and cur - new >= options.reuse_gain * promised:
                    accepted, fresh = True, False
                    factor_age += 1
                    dx = dxv.reshape(t, n)
                elif options.verbose:
                    print(f"  chord step rejected: it bought {(cur - new) / promised:.3g} of its promise")
        if not accepted:
            grad, blocks = _assemble(problem, structure, feats, jt, costs, lin, product_dtype, threads)
            matrix = BandedMatrix(blocks, factor_dtype, threads)
            diag = matrix.diagonal
            for _ in range(12):
                dvec = diag * damping + 1e-9 * damping / scales ** 2
                try:
                    c = matrix.factor(dvec)
                except LinAlgError:
                    damping, nu = damping * nu, nu * 2.0
                    continue
                factorizations += 1
                g = grad.reshape(-1)
                dxv = -c.solve(g)
                refined = factor_dtype == np.float64
                while True:
                    # merit = sum W e^2: its Gauss-Newton model decreases by -g.dx + dx^T D dx (see the module
                    # docstring)
                    predicted = float(-g @ dxv + dxv @ (dvec * dxv))
                    dx = dxv.reshape(t, n)
                    x_new = x + dx
                    f_new, jt_new = evaluate(x_new, jacobian=False), None
                    new = merit(f_new)
                    gain = (cur - new) / predicted if predicted > 0 else -1.0
                    if refined or (np.isfinite(new) and (gain > 0 or new <= cur)):
                        break
                    # a rejected single-precision step: refine it once in double precision before shortening it
                    # (on an ill-conditioned system its rounding may be what failed it; on the bench clips the
                    # refinement changed an accepted step by 0.02-0.6 % and its predicted decrease by < 1e-6)
                    r = -g - _band_matvec(blocks, dx, threads).reshape(-1) - dvec * dxv
                    dxv = dxv + c.solve(r)
                    refined = True
                    if options.verbose:
                        print(f"  step rejected (gain {gain:.3g}): refined in double precision")
                if np.isfinite(new) and (gain > 0 or new <= cur):
                    accepted = True
                    damping = max(options.min_damping,
                                  damping * max(options.damping_decrease, 1.0 - (2.0 * min(gain, 1.0) - 1.0) ** 3))
                    nu = 2.0
                    factor, factor_age = c, 0
                    break
                # rejected: shorter steps along the same direction cost evaluations only, not factorizations
                for alpha in options.backtrack:
                    x_try = x + alpha * dx
                    f_try, jt_try = evaluate(x_try, jacobian=False), None
                    m_try = merit(f_try)
                    if np.isfinite(m_try) and cur - m_try >= 0.25 * alpha * predicted:
                        accepted = True
                        x_new, f_new, jt_new, new, dx = x_try, f_try, jt_try, m_try, alpha * dx
                        if options.verbose:
                            print(f"  step rejected (gain {gain:.3g}); {alpha:g} of it accepted")
                        break
                damping, nu = max(damping, 1e-9) * nu, nu * 2.0
                if accepted:
                    factor, factor_age = c, 0
                    break
        if not accepted:
            status, message = "failed", "Levenberg-Marquardt could not find a descent step"
            break
        rel = (cur - new) / max(abs(cur), 1e-300)
        last_rel = rel
        if not fresh and rel < options.tolerance:
            factor_age = options.reuse  # nearly no progress: the next step is a fresh one, which may end the solve
        x = x_new
        feats, jt, cur = f_new, jt_new, new
        step = float(np.max(np.abs(dx.reshape(-1)) / scales)) if dx.size else 0.0
        if options.verbose:
            print(f"it {it} {'fresh' if fresh else 'chord'} ({factorizations} factorisations) merit {cur:.6g} "
                  f"rel {rel:.3g} step {step:.3g} damping {damping:.3g}")
        # a chord step that gained little says nothing about convergence: only fresh steps may end the solve
        small = fresh and (rel < options.tolerance or step < options.step_tolerance)
        progress = rel < options.multiplier_tolerance or step < options.step_tolerance
        if small and not _inequality_ok(problem, feats, values) and ineq_growths < options.max_penalty_growths:
            # an inner solution that still violates an inequality beyond tolerance: stiffen those penalties
            cost_terms = [replace(tm, weight=tm.weight * options.penalty_growth)
                          if tm.kind == "inequality" and _inequality_violation(tm, values(tm, feats))
                          > problem.inequality_tolerance else tm for tm in cost_terms]
            ineq_growths += 1
            cur = merit(feats)
            damping = min(damping, options.damping_reset)
            factor = None
            if options.verbose:
                worst_ineq = [f"{tm.name}:{_inequality_violation(tm, values(tm, feats)):.2g}"
                              for tm in problem.terms if tm.kind == "inequality"]
                print("  inequality penalties stiffened:", worst_ineq)
            continue
        if not cons:
            if small and _inequality_ok(problem, feats, values):
                status, message = "converged", f"converged in {it} iterations"
                break
            continue
        at = [values(c.term, feats) for c in cons]
        worst = max((float(c.violation(v).max()) if v.size else 0.0 for c, v in zip(cons, at)), default=0.0)
        if small and worst <= problem.tolerance and _inequality_ok(problem, feats, values):
            status, message = "converged", f"converged in {it} iterations"
            break
        if progress:
            mus = [c.mu for c in cons]
            viols = [c.update(v, problem.tolerance, options) for c, v in zip(cons, at)]
            if any(c.mu is not m for c, m in zip(cons, mus)):
                factor = None  # a penalty grew: the old factorization no longer models the problem
            if options.verbose:
                print("  multipliers updated; violations", [f"{c.term.name}:{v:.2g}" for c, v in zip(cons, viols)])
            cur = merit(feats)
            damping = min(damping, options.damping_reset)
    seconds = time.perf_counter() - start
    objective = {}
    violations = {}
    for tm in cost_terms:
        objective[tm.name] = objective.get(tm.name, 0.0) + _term_cost(tm, values(tm, feats))
        if tm.kind == "inequality":
            v = _inequality_violation(tm, values(tm, feats))
            violations[tm.name] = max(violations.get(tm.name, 0.0), v)
    for c in cons:
        v = values(c.term, feats)
        violations[c.term.name] = max(violations.get(c.term.name, 0.0), float(c.violation(v).max()) if v.size else 0.0)
    return SolveReport(x=x, status=status, iterations=it, seconds=seconds, objective=objective,
                       violations=violations, message=message, factorizations=factorizations, evaluations=evaluations)
