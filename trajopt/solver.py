"""Solution of a :class:`~trajopt.problem.Problem`: Levenberg-Marquardt on the banded Gauss-Newton system.

:mod:`trajopt.transcription` turns the problem's terms into the block-banded Gauss-Newton matrix ``H`` and the
gradient at a point; it is factorised with LAPACK's banded Cholesky (:mod:`trajopt.banded`: on two cores, its two
halves side by side), so every iteration costs time linear in the number of frames.

Equality constraints are handled by the method of multipliers (augmented Lagrangian): each is a quadratic penalty of
weight ``mu`` shifted by its multiplier, and the multipliers are updated between Gauss-Newton steps (once the
objective's relative decrease is below ``multiplier_tolerance``) until the largest violation is below the problem's
tolerance. Inequalities (no penetration, joint limits) are stiff one-sided penalties ``W s(v)^2`` with ``s`` a
Huber-smoothed hinge (zero where satisfied, so satisfied constraints exert no force); their violations must end below
the problem's ``inequality_tolerance``, and their penalties grow where an inner solution leaves them above it. Robust
(Huber) terms are re-weighted at every iteration (IRLS).

Each iteration takes one of two steps (:class:`_Solve`):

* a *chord step* (:meth:`_Solve.chord_step`) reuses the last factorisation with the new gradient, near a solution
  and after a multiplier update, where the matrix hardly changes; it is kept only when it buys a fair share of its
  first-order promise;
* otherwise a *fresh step* (:meth:`_Solve.fresh_step`) factorises ``H + D`` anew (in single precision by default: a
  step the merit rejects is refined once in double precision, :meth:`_Solve.refined_step`), and a rejected step is
  first shortened along its direction (:meth:`_Solve.line_search`) before the damping grows.

Then the multipliers or the inequality penalties may be updated (:meth:`_Solve.update_multipliers`,
:meth:`_Solve.stiffen_inequalities`). Only fresh steps may end the solve.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, fields, replace
from typing import Any, Mapping

import numpy as np

from motionfix.options import option
from motionfix.threads import cores

from .banded import BandedMatrix
from .problem import Problem, Term
from .symbolic import evaluate_stages_buffered
from .transcription import (_accumulate, _assemble, _band_matvec, _gradient, _inequality_linearization,
                            _inequality_ok, _inequality_violation, _robust_weights, _Structure, _term_cost,
                            _term_values)

__all__ = ["SolverOptions", "SolveReport", "solve"]

#: factorisations tried per fresh step, the damping growing after each failed or rejected one
_MAX_FACTOR_TRIES = 12
#: the damping's floor term, relative to the damping: ``D = damping (diag(H) + _SCALE_DAMPING / scale^2)`` keeps
#: ``H + D`` positive definite where a variable has no curvature
_SCALE_DAMPING = 1e-9
#: Nielsen's damping growth factor ``nu``: reset to ``_NU_START`` after a good step, multiplied by ``_NU_GROWTH``
#: after every failed or rejected one (the damping grows by ``nu`` each time)
_NU_START = 2.0
_NU_GROWTH = 2.0
#: the damping grows from at least this after a rejected step (a damping of zero would never grow)
_MIN_DAMPING_ON_REJECT = 1e-9
#: a shortened step of length ``alpha`` is accepted when it buys this share of ``alpha`` times the predicted decrease
_BACKTRACK_GAIN = 0.25
#: an equality penalty grows where its violation exceeds this many tolerances ...
_GROWTH_VIOLATION = 10.0
#: ... and did not shrink below this share of the previous one
_GROWTH_PROGRESS = 0.5
#: floor of a denominator that may be zero (a zero objective, a zero penalty weight)
_TINY = 1e-300


@dataclass(frozen=True)
class SolverOptions:
    """Levenberg-Marquardt / augmented-Lagrangian settings, each field with its help (:mod:`motionfix.options`);
    a config file's solver table sets any of them (:meth:`from_dict`); none is a command-line flag.

    Raises:
        ValueError: a field out of its range, named with its value.
    """

    max_iterations: int = option(30, "Gauss-Newton iterations in total (fresh factorisations and chord steps)",
                                 cli=False)
    tolerance: float = option(3e-3, "relative decrease of the objective below which a fresh step ends the solve",
                              cli=False)
    multiplier_tolerance: float = option(1e-2, "relative decrease of the objective below which the constraint "
                                               "multipliers are updated", cli=False)
    step_tolerance: float = option(1e-4, "largest scaled step (step / variable scale) below which a fresh step ends "
                                         "the solve", cli=False)
    damping: float = option(1e-6, "initial Levenberg-Marquardt damping, relative to the diagonal of the "
                                  "Gauss-Newton matrix", cli=False)
    damping_decrease: float = option(0.1, "smallest factor on the damping after a step that did as well as its model "
                                          "predicted (Nielsen's rule max(damping_decrease, 1 - (2 gain - 1)^3))",
                                     cli=False)
    damping_reset: float = option(1e-3, "cap on the damping after a multiplier update or a penalty stiffening (the "
                                        "problem changed)", cli=False)
    min_damping: float = option(1e-6, "floor of the damping after a good step (a too-confident Gauss-Newton step is "
                                      "rejected, and every rejection costs a factorisation)", cli=False)
    float32_products: bool = option(True, "form the Gauss-Newton matrix's products F^T diag(q) F in single precision "
                                          "(the gradient, the merit and the convergence tests stay double)",
                                    cli=False)
    float32_factorization: bool = option(True, "factorise H + D in single precision; a step the merit rejects is "
                                               "refined once in double precision before it is shortened", cli=False)
    penalty_growth: float = option(10.0, "factor on a constraint's penalty weight when its violation did not shrink "
                                         "enough", cli=False)
    max_penalty_growths: int = option(4, "cap on how often a penalty may grow", cli=False)
    backtrack: tuple[float, ...] = option((0.5, 0.25, 0.1, 0.03, 0.01),
                                          "step lengths tried along a rejected direction before the damping grows "
                                          "(each costs an evaluation, not a factorisation)", cli=False)
    reuse: int = option(8, "consecutive chord steps allowed on the last factorisation (0: none)", cli=False)
    reuse_below: float = option(0.05, "chord steps are tried only once the last relative decrease of the merit is "
                                      "below this", cli=False)
    reuse_gain: float = option(0.25, "a chord step is kept when it buys at least this share of its first-order "
                                     "promise -g.dx", cli=False)
    threads: int = option(2, "threads for the Gauss-Newton products and the banded Cholesky (1 or 2, at most the "
                             "CPU count; the same result to rounding)", cli=False)
    verbose: bool = option(False, "print one line per iteration and per multiplier or penalty update", cli=False)

    def __post_init__(self):
        object.__setattr__(self, "backtrack", tuple(float(a) for a in self.backtrack))
        for name in ("max_iterations", "max_penalty_growths", "reuse"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ValueError(f"SolverOptions.{name} must be a non-negative integer, got {v!r}")
        for name in ("tolerance", "multiplier_tolerance", "step_tolerance", "damping", "damping_reset",
                     "min_damping", "reuse_below", "reuse_gain", "damping_decrease"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"SolverOptions.{name} must be >= 0, got {getattr(self, name)!r}")
        if not self.penalty_growth >= 1:
            raise ValueError(f"SolverOptions.penalty_growth must be >= 1, got {self.penalty_growth!r}")
        if not all(0 < a <= 1 for a in self.backtrack):
            raise ValueError(f"SolverOptions.backtrack must hold step lengths in (0, 1], got {self.backtrack!r}")
        if self.threads < 1:
            raise ValueError(f"SolverOptions.threads must be >= 1, got {self.threads!r}")

    def to_dict(self) -> dict:
        """Field name -> value (``backtrack`` as a list), ready for a TOML or JSON config file's solver table."""
        return {f.name: (list(v) if isinstance(v, tuple) else v)
                for f in fields(self) for v in (getattr(self, f.name),)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "config") -> "SolverOptions":
        """Options from a config file's solver table (missing fields keep their defaults).

        Raises:
            ValueError: an unknown key, or a value of the wrong type or out of range, named with ``source``.
        """
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"{source}: unknown solver options {unknown}; known: {', '.join(sorted(known))}")
        defaults, values = cls(), {}
        for k, v in data.items():
            d = getattr(defaults, k)
            if isinstance(d, bool):
                ok = isinstance(v, bool)
            elif isinstance(d, int):
                ok = isinstance(v, (int, float)) and not isinstance(v, bool) and float(v).is_integer()
                v = int(v) if ok else v
            elif isinstance(d, float):
                ok = isinstance(v, (int, float)) and not isinstance(v, bool)
                v = float(v) if ok else v
            else:  # backtrack: a list of step lengths
                ok = isinstance(v, (list, tuple)) and all(isinstance(a, (int, float)) and not isinstance(a, bool)
                                                          for a in v)
            if not ok:
                raise ValueError(f"{source}: solver option {k!r} must be like {d!r}, got {v!r}")
            values[k] = v
        try:
            return cls(**values)
        except ValueError as e:
            raise ValueError(f"{source}: {e}") from None


@dataclass
class SolveReport:
    """What :func:`solve` did.

    Attributes:
        x: (T, n) corrections at the solution.
        status: ``"converged"``, ``"iteration_limit"`` or ``"failed"``.
        iterations: Gauss-Newton iterations.
        seconds: wall time.
        objective: term name -> value (sum of weighted squared residuals, robust where the term is robust; for
            inequalities, the penalty at its final stiffness; for equalities, the squared violation times the
            penalty weight).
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


class _Constraint:
    """Multiplier state of one equality term: multipliers ``lam`` and penalties ``mu`` (T', k), both starting from
    the term (0 and its weight)."""

    def __init__(self, term: Term):
        self.term = term
        self.lam = np.zeros_like(term.target)
        self.mu = term.weight.copy()
        self.growths = 0
        self.last_violation = np.inf

    def violation(self, v: np.ndarray) -> np.ndarray:
        """(T', k) ``|v|``, zero where the constraint is switched off (zero weight)."""
        return np.where(self.term.weight > 0, np.abs(v), 0.0)

    def worst(self, v: np.ndarray) -> float:
        """The largest violation at the term's values ``v`` (0 for an empty term)."""
        return float(self.violation(v).max()) if v.size else 0.0

    def linearization(self, v: np.ndarray):
        """Effective weights and residual offsets ``(W, e)`` so that the AL term is ``sum W (e + dv)^2``."""
        return self.mu, v + self.lam / np.maximum(self.mu, _TINY)

    def value(self, v: np.ndarray) -> float:
        """The augmented Lagrangian's share ``sum lam v + mu v^2 / 2`` at values ``v``."""
        mu = np.maximum(self.mu, _TINY)
        return float(np.sum(self.lam * v + 0.5 * mu * v * v))

    def update(self, v: np.ndarray, tolerance: float, options: SolverOptions) -> float:
        """First-order multiplier update at ``v``; the penalty grows (a new ``mu`` array) where the violation stays
        above ``_GROWTH_VIOLATION`` tolerances and did not shrink enough. Returns the largest violation."""
        self.lam = self.lam + self.mu * v
        viol = self.worst(v)
        if (viol > _GROWTH_VIOLATION * tolerance and viol > _GROWTH_PROGRESS * self.last_violation
                and self.growths < options.max_penalty_growths):
            self.mu = self.mu * options.penalty_growth
            self.growths += 1
        self.last_violation = viol
        return viol


@dataclass
class _Step:
    """An accepted step: the new point ``x`` (T, n), its features (T, m) and merit, the step ``dx`` taken, and
    whether it came from a fresh factorisation."""

    x: np.ndarray
    feats: np.ndarray
    merit: float
    dx: np.ndarray
    fresh: bool


class _Solve:
    """One run of :func:`solve`: the current point, the damping and the last factorisation, and the named steps."""

    def __init__(self, problem: Problem, options: SolverOptions, x0: np.ndarray | None):
        t, n = problem.n_frames, problem.variables.size
        self.problem, self.options, self.shape = problem, options, (t, n)
        self.x = np.zeros((t, n)) if x0 is None else np.array(x0, float, copy=True)
        self.cost_terms = [tm for tm in problem.terms if tm.kind != "equality"]  # inequalities may stiffen
        self.constraints = [_Constraint(tm) for tm in problem.terms if tm.kind == "equality"]
        self.structure = _Structure(problem)
        self.scales = np.tile(problem.variables.scales, t)
        self.evaluator = evaluate_stages_buffered(problem.stage, t)
        self.product_dtype = np.float32 if options.float32_products else np.float64
        self.factor_dtype = np.float32 if options.float32_factorization else np.float64
        self.threads = max(1, min(int(options.threads), cores()))
        self.evaluations = self.factorizations = 0
        self.memo: dict[int, tuple[np.ndarray, dict]] = {}
        self.feats, self.jac = self.evaluate(self.x)
        self.merit_value = self.merit(self.feats)
        self.damping, self.nu = options.damping, _NU_START
        self.inequality_growths = 0
        self.factor = None  # the last banded Cholesky factor of H + D, reused while its steps keep paying off
        self.factor_age = 0
        self.last_rel = np.inf

    # ---- evaluation -------------------------------------------------------------------------------------------------
    def evaluate(self, x: np.ndarray, jacobian: bool = True):
        """Features (T, m) at ``x`` and, with ``jacobian``, their Jacobians (T, m, n) (counted in ``evaluations``)."""
        self.evaluations += jacobian
        return self.evaluator(x, self.problem.poses, self.problem.globals, jacobian)

    def values(self, tm: Term, feats: np.ndarray) -> np.ndarray:
        """:func:`_term_values`, read-only, once per term and features array (the merit, the linearisation and the
        convergence tests ask for the same ones; kept for the current point and the last trial point)."""
        held = self.memo.get(id(feats))
        if held is None or held[0] is not feats:
            if len(self.memo) >= 2:
                self.memo.pop(next(iter(self.memo)))
            held = self.memo[id(feats)] = (feats, {})
        key = (id(tm.rows), id(tm.target), tm.stencil)
        v = held[1].get(key)
        if v is None:
            v = held[1][key] = _term_values(tm, feats)
            v.flags.writeable = False
        return v

    def merit(self, feats: np.ndarray) -> float:
        """The augmented Lagrangian ``sum W e^2`` over costs, inequality penalties and equalities at ``feats``."""
        total = sum(_term_cost(tm, self.values(tm, feats)) for tm in self.cost_terms)
        return total + sum(2.0 * c.value(self.values(c.term, feats)) for c in self.constraints)

    def linearize(self, feats: np.ndarray):
        """``(costs, constraints)``: ``(term, (W, e))`` pairs of the Gauss-Newton model at ``feats``."""
        costs = []
        for tm in self.cost_terms:
            v = self.values(tm, feats)
            if tm.kind == "inequality":
                costs.append((tm, _inequality_linearization(tm, v)))
            else:
                costs.append((tm, (_robust_weights(tm, v, tm.weight), v)))
        return costs, [(c.term, c.linearization(self.values(c.term, feats))) for c in self.constraints]

    # ---- steps ------------------------------------------------------------------------------------------------------
    def chord_allowed(self) -> bool:
        """Whether the last factorisation may be reused: it exists, is young enough, and the merit barely moves."""
        o = self.options
        return self.factor is not None and self.factor_age < o.reuse and self.last_rel < o.reuse_below

    def chord_step(self, costs, constraints) -> _Step | None:
        """A step with the last factorisation and the new gradient, kept when it buys ``reuse_gain`` of its
        first-order promise ``-g.dx`` (``None``: rejected, a fresh step follows)."""
        t, n = self.shape
        h, _ = _accumulate(self.problem, t, self.feats.shape[1], costs, constraints, with_weights=False)
        g = _gradient(h, self.jac).reshape(-1)
        dxv = -self.factor.solve(g)
        promised = float(-g @ dxv)
        if not promised > 0:  # (also NaN)
            return None
        x_new = self.x + dxv.reshape(t, n)
        f_new = self.evaluate(x_new, jacobian=False)
        new = self.merit(f_new)
        if np.isfinite(new) and self.merit_value - new >= self.options.reuse_gain * promised:
            self.factor_age += 1
            return _Step(x_new, f_new, new, dxv.reshape(t, n), fresh=False)
        if self.options.verbose:
            print(f"  chord step rejected: it bought {(self.merit_value - new) / promised:.3g} of its promise")
        return None

    def fresh_step(self, costs, constraints) -> _Step | None:
        """Levenberg-Marquardt: factorise ``H + D`` with growing damping until a step (or a shortened one) lowers the
        merit; the damping then follows Nielsen's rule. ``None`` after ``_MAX_FACTOR_TRIES`` failures."""
        from scipy.linalg import LinAlgError

        o = self.options
        grad, blocks = _assemble(self.problem, self.structure, self.feats, self.jac, costs, constraints,
                                 self.product_dtype, self.threads)
        matrix = BandedMatrix(blocks, self.factor_dtype, self.threads)
        diag = matrix.diagonal
        g = grad.reshape(-1)
        for _ in range(_MAX_FACTOR_TRIES):
            dvec = diag * self.damping + _SCALE_DAMPING * self.damping / self.scales ** 2
            try:
                c = matrix.factor(dvec)
            except LinAlgError:
                self.damping, self.nu = self.damping * self.nu, self.nu * _NU_GROWTH
                continue
            self.factorizations += 1
            step, dx, gain, predicted = self.refined_step(c, blocks, g, dvec)
            if step is not None:
                self.damping = max(o.min_damping, self.damping * max(o.damping_decrease,
                                                                     1.0 - (2.0 * min(gain, 1.0) - 1.0) ** 3))
                self.nu = _NU_START
                self.factor, self.factor_age = c, 0
                return step
            step = self.line_search(dx, predicted, gain)
            self.damping, self.nu = max(self.damping, _MIN_DAMPING_ON_REJECT) * self.nu, self.nu * _NU_GROWTH
            if step is not None:
                self.factor, self.factor_age = c, 0
                return step
        return None

    def refined_step(self, c, blocks, g: np.ndarray, dvec: np.ndarray):
        """The step ``-(H + D)^{-1} g`` of factor ``c``; where single precision and rejected by the merit, refined
        once with a double-precision residual. Returns ``(step, or None if the merit rejects it; its (T, n) direction;
        its gain; its predicted decrease)``."""
        t, n = self.shape
        dxv = -c.solve(g)
        refined = self.factor_dtype == np.float64
        while True:
            # merit = sum W e^2: its Gauss-Newton model decreases by -g.dx + dx^T D dx
            predicted = float(-g @ dxv + dxv @ (dvec * dxv))
            dx = dxv.reshape(t, n)
            x_new = self.x + dx
            f_new = self.evaluate(x_new, jacobian=False)
            new = self.merit(f_new)
            gain = (self.merit_value - new) / predicted if predicted > 0 else -1.0
            good = np.isfinite(new) and (gain > 0 or new <= self.merit_value)
            if refined or good:
                break
            # a rejected single-precision step: its rounding may be what failed it
            r = -g - _band_matvec(blocks, dx, self.threads).reshape(-1) - dvec * dxv
            dxv = dxv + c.solve(r)
            refined = True
            if self.options.verbose:
                print(f"  step rejected (gain {gain:.3g}): refined in double precision")
        return (_Step(x_new, f_new, new, dx, fresh=True) if good else None), dx, gain, predicted

    def line_search(self, dx: np.ndarray, predicted: float, gain: float) -> _Step | None:
        """The first of the ``backtrack`` lengths ``alpha`` along the rejected step ``dx`` whose merit decrease is at
        least ``_BACKTRACK_GAIN * alpha * predicted`` (evaluations only, no factorisation), or ``None``."""
        for alpha in self.options.backtrack:
            x_try = self.x + alpha * dx
            f_try = self.evaluate(x_try, jacobian=False)
            m_try = self.merit(f_try)
            if np.isfinite(m_try) and self.merit_value - m_try >= _BACKTRACK_GAIN * alpha * predicted:
                if self.options.verbose:
                    print(f"  step rejected (gain {gain:.3g}); {alpha:g} of it accepted")
                return _Step(x_try, f_try, m_try, alpha * dx, fresh=True)
        return None

    # ---- between steps ----------------------------------------------------------------------------------------------
    def accept(self, step: _Step) -> tuple[float, float]:
        """Move to ``step``; returns its relative merit decrease and its largest scaled component."""
        rel = (self.merit_value - step.merit) / max(abs(self.merit_value), _TINY)
        self.last_rel = rel
        if not step.fresh and rel < self.options.tolerance:
            self.factor_age = self.options.reuse  # nearly no progress: the next step is a fresh one
        self.x, self.feats, self.jac, self.merit_value = step.x, step.feats, None, step.merit
        size = float(np.max(np.abs(step.dx.reshape(-1)) / self.scales)) if step.dx.size else 0.0
        return rel, size

    def inequalities_ok(self) -> bool:
        """All inequality terms (as specified) within the problem's ``inequality_tolerance`` at the current point."""
        return _inequality_ok(self.problem, self.feats, self.values)

    def stiffen_inequalities(self) -> None:
        """Multiply the penalty of every inequality still violated beyond tolerance by ``penalty_growth``."""
        o, tol = self.options, self.problem.inequality_tolerance
        self.cost_terms = [replace(tm, weight=tm.weight * o.penalty_growth)
                           if tm.kind == "inequality" and _inequality_violation(tm, self.values(tm, self.feats)) > tol
                           else tm for tm in self.cost_terms]
        self.inequality_growths += 1
        self._problem_changed()
        self.factor = None
        if o.verbose:
            worst = [f"{tm.name}:{_inequality_violation(tm, self.values(tm, self.feats)):.2g}"
                     for tm in self.problem.terms if tm.kind == "inequality"]
            print("  inequality penalties stiffened:", worst)

    def update_multipliers(self, at) -> None:
        """First-order multiplier update of every equality at its values ``at``; a grown penalty drops the
        factorisation."""
        mus = [c.mu for c in self.constraints]
        viols = [c.update(v, self.problem.tolerance, self.options) for c, v in zip(self.constraints, at)]
        if any(c.mu is not m for c, m in zip(self.constraints, mus)):
            self.factor = None  # a penalty grew: the old factorization no longer models the problem
        if self.options.verbose:
            print("  multipliers updated; violations",
                  [f"{c.term.name}:{v:.2g}" for c, v in zip(self.constraints, viols)])
        self._problem_changed()

    def _problem_changed(self) -> None:
        self.merit_value = self.merit(self.feats)
        self.damping = min(self.damping, self.options.damping_reset)

    # ---- the loop ---------------------------------------------------------------------------------------------------
    def run(self) -> tuple[str, str, int]:
        """Iterate to convergence or the iteration limit; returns ``(status, message, iterations)``."""
        o = self.options
        it = 0
        while it < o.max_iterations:
            it += 1
            if self.jac is None:  # trial points are evaluated without Jacobians: the accepted one gets its own now
                self.feats, self.jac = self.evaluate(self.x)
            costs, constraints = self.linearize(self.feats)
            step = self.chord_step(costs, constraints) if self.chord_allowed() else None
            if step is None:
                step = self.fresh_step(costs, constraints)
            if step is None:
                return "failed", "Levenberg-Marquardt could not find a descent step", it
            rel, size = self.accept(step)
            if o.verbose:
                print(f"it {it} {'fresh' if step.fresh else 'chord'} ({self.factorizations} factorisations) merit "
                      f"{self.merit_value:.6g} rel {rel:.3g} step {size:.3g} damping {self.damping:.3g}")
            # a chord step that gained little says nothing about convergence: only fresh steps may end the solve
            small = step.fresh and (rel < o.tolerance or size < o.step_tolerance)
            progress = rel < o.multiplier_tolerance or size < o.step_tolerance
            if small and not self.inequalities_ok() and self.inequality_growths < o.max_penalty_growths:
                self.stiffen_inequalities()  # an inner solution still violating an inequality beyond tolerance
                continue
            if not self.constraints:
                if small and self.inequalities_ok():
                    return "converged", f"converged in {it} iterations", it
                continue
            at = [self.values(c.term, self.feats) for c in self.constraints]
            worst = max((c.worst(v) for c, v in zip(self.constraints, at)), default=0.0)
            if small and worst <= self.problem.tolerance and self.inequalities_ok():
                return "converged", f"converged in {it} iterations", it
            if progress:
                self.update_multipliers(at)
        return "iteration_limit", f"no convergence within {o.max_iterations} iterations", it

    def summary(self) -> tuple[dict, dict]:
        """``(objective, violations)`` by term name at the current point (the two joint-limit sides, like any terms
        of one name, summed and maximised)."""
        objective, violations = {}, {}
        for tm in self.cost_terms:
            objective[tm.name] = objective.get(tm.name, 0.0) + _term_cost(tm, self.values(tm, self.feats))
            if tm.kind == "inequality":
                v = _inequality_violation(tm, self.values(tm, self.feats))
                violations[tm.name] = max(violations.get(tm.name, 0.0), v)
        for c in self.constraints:
            violations[c.term.name] = max(violations.get(c.term.name, 0.0), c.worst(self.values(c.term, self.feats)))
        return objective, violations


def solve(problem: Problem, options: SolverOptions = SolverOptions(), x0: np.ndarray | None = None) -> SolveReport:
    """Minimise the problem's costs subject to its constraints.

    Args:
        problem: the :class:`~trajopt.problem.Problem`.
        options: the solver's settings.
        x0: optional (T, n) starting corrections (default: none); not modified.

    Returns:
        A :class:`SolveReport` with the corrections at the last accepted point (``status`` ``"converged"`` only
        where a fresh step's decrease or size fell below the tolerances with every constraint within its tolerance).
        Deterministic: the same problem and options give the same report, whatever ``threads`` (to rounding).
    """
    start = time.perf_counter()
    run = _Solve(problem, options, x0)
    status, message, iterations = run.run()
    objective, violations = run.summary()
    return SolveReport(x=run.x, status=status, iterations=iterations, seconds=time.perf_counter() - start,
                       objective=objective, violations=violations, message=message,
                       factorizations=run.factorizations, evaluations=run.evaluations)
