"""What a clean returns: :class:`CleanResult` and its :class:`SolveStats` (shared by the kinematic stage, which
builds them, and the pipeline, which adds the dynamics stage's result)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from motionfix.motion import Motion

from .config import CleanConfig

__all__ = ["CleanResult", "SolveStats", "STATUSES", "SOLVER_NAME", "INPUT_MOVED_KEY"]

#: ``metadata["clean"][INPUT_MOVED_KEY]`` of a cleaned motion: the vertical shift (m) the kinematic stage applied to
#: the input to put its fitted ground at ``y = 0`` (``CleanConfig.place_on_floor``); 0.0 when it did not move it.
INPUT_MOVED_KEY = "input_moved_m"

STATUSES = ("converged", "iteration_limit", "infeasible", "failed")
SOLVER_NAME = "levenberg-marquardt (banded Cholesky) + augmented Lagrangian"
@dataclass(frozen=True)
class SolveStats:
    """Solver statistics of a clean.

    Attributes:
        solver: the method.
        iterations: Gauss-Newton iterations, summed over windows.
        seconds: wall time of the whole clean (ground, contacts, problem, solve, result), s.
        converged: all windows converged.
        windows: number of windows.
        tolerance: the constraint tolerance, m or rad.
        violations: constraint name -> largest violation over all windows, m or rad.
        window_status: status of each window.
    """

    solver: str
    iterations: int
    seconds: float
    converged: bool
    windows: int
    tolerance: float
    violations: dict = field(default_factory=dict)
    window_status: tuple[str, ...] = ()


@dataclass(frozen=True, eq=False)
class CleanResult:
    """What :func:`clean` returns.

    Attributes:
        motion: the cleaned :class:`Motion` (``metadata["clean"]`` records status, objective and config).
        input: the input motion.
        contacts: the :class:`~motionfix.contacts.ContactSchedule` used.
        ground: the :class:`~motionfix.ground.Ground` used.
        objective: term name -> value at the solution (weighted sums of squares).
        stats: :class:`SolveStats`.
        status: ``"converged"``, ``"iteration_limit"``, ``"infeasible"`` or ``"failed"``.
        warnings: what the user should know (short clip, no contact, input below the ground, ...).
        config: the resolved :class:`CleanConfig`.
        dynamics: results of the dynamics stage (a :class:`~trajopt.dynamics.DynamicsResult`; ``None`` unless it
            ran).
        input_moved_m: the vertical shift (m) applied to the input to put its fitted ground at ``y = 0`` (0.0 when
            it was not moved; also ``motion.metadata["clean"]["input_moved_m"]``).
    """

    motion: Motion
    input: Motion
    contacts: Any
    ground: Any
    objective: dict
    stats: SolveStats
    status: str
    warnings: tuple[str, ...]
    config: CleanConfig
    dynamics: Any = None
    input_moved_m: float = 0.0

    @property
    def converged(self) -> bool:
        return self.status == "converged"

    def summary(self) -> dict:
        """A JSON-ready summary (status, statistics, objective, warnings, contacts, ground, config)."""
        return {
            "status": self.status,
            "solver": self.stats.solver,
            "iterations": self.stats.iterations,
            "seconds": self.stats.seconds,
            "windows": self.stats.windows,
            "window_status": list(self.stats.window_status),
            "constraint_tolerance": self.stats.tolerance,
            "constraint_violations": dict(self.stats.violations),
            "objective": dict(self.objective),
            "warnings": list(self.warnings),
            INPUT_MOVED_KEY: self.input_moved_m,
            "contacts": self.contacts.to_dict() if hasattr(self.contacts, "to_dict") else None,
            "ground": self.ground.describe() if hasattr(self.ground, "describe") else repr(self.ground),
            "config": self.config.to_dict(),
            "dynamics": self.dynamics.summary() if self.dynamics is not None else None,
        }


