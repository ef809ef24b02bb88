"""Transcription of a :class:`~trajopt.problem.Problem` into the banded Gauss-Newton system the solver steps on.

Every term of a problem is a residual on *feature rows* of the per-frame stage function
(:func:`trajopt.symbolic.stage_function`) combined over a few consecutive frames by a fixed stencil (``(1,)``: one
frame; ``(1, -2, 1)``: acceleration; ``(-1, 1)``: a stance point's motion between frames). Because a residual row
only ever involves one feature row, the Gauss-Newton matrix of all terms together is

    H[s, s + d] = F_s^T diag(q_d[s]) F_{s+d},    d = 0 .. K - 1,

with ``F_s`` the (m, n) feature Jacobian of frame ``s`` from CasADi and ``q_d`` (T, m) weights accumulated from the
stencils (:func:`_accumulate`). ``H`` is block-banded (half bandwidth ``K n - 1`` in frame-major order);
:func:`_assemble` forms its blocks ``H_d`` (T - d, n, n) and the gradient, :func:`_band_matvec` multiplies by it.

Here too: a term's values at the features (:func:`_term_values`), its robust (IRLS) weights, the smoothed hinge of
the inequalities and their Gauss-Newton linearisation, and each term's cost. All functions are pure: they read the
features, Jacobians and terms and return new arrays (or fill the ``out`` arrays they are given).
"""
from __future__ import annotations

import numpy as np

from motionfix.threads import split_frames

from .problem import Problem, Term

#: floor of a denominator that may be zero (a zero residual norm, a zero penalty weight)
_TINY = 1e-300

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
    scale = np.where(norm > term.huber, term.huber / np.maximum(norm, _TINY), 1.0)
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
    """The term's share of the objective at its values ``v`` (T', k): ``sum W v^2``, robust (Huber, per group) where
    the term is, ``sum W s(v)^2`` for an inequality (:func:`_hinge_value`)."""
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


def _row_span(rows: np.ndarray) -> slice:
    """The smallest slice holding all of ``rows`` (``slice(0, 0)`` for none)."""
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
    """The largest ``max(0, -v)`` of an inequality term over its switched-on entries (0 for none), in its unit."""
    on = term.weight > 0
    return float(np.max(np.where(on, np.maximum(0.0, -v), 0.0))) if v.size else 0.0


def _inequality_ok(problem: Problem, feats: np.ndarray, values=_term_values) -> bool:
    """All inequality terms (as specified: stiffened copies share their rows and targets) within tolerance
    (``values``: a term's values at ``feats``, :func:`_term_values` or a memo of it)."""
    return all(_inequality_violation(tm, values(tm, feats)) <= problem.inequality_tolerance
               for tm in problem.terms if tm.kind == "inequality")
