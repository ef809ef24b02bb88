"""trajopt: the CasADi trajectory optimizer that cleans motions.

``trajopt.clean(motion)`` returns a :class:`CleanResult` whose ``motion`` is smooth, foot-locked, on and above the
ground and within joint limits while staying close to the input. The pieces, separable:

* :mod:`trajopt.symbolic`: CasADi forward kinematics of the skeleton about an input pose (per-frame features and
  their Jacobians);
* :mod:`trajopt.problem`: the problem specification (named, scaled terms and constraints);
* :mod:`trajopt.solver`: its transcription into a banded least-squares system, solved by Levenberg-Marquardt with an
  augmented Lagrangian;
* :mod:`trajopt.banded`: the banded Cholesky of its Gauss-Newton matrix (whole, or split over two threads);
* :mod:`trajopt.kinematic`: the kinematic stage (ground, contacts, windows and its result);
* :mod:`trajopt.dynamics`: the dynamics stage (centroidal QP, pose re-fit, ballistic flight);
* :mod:`trajopt.pipeline`: :func:`clean`, the kinematic stage then the dynamics stage (neither stage imports the
  other or the pipeline);
* :mod:`trajopt.result`: :class:`CleanResult`, :class:`SolveStats`.

CasADi is imported when a stage is built, not at ``import trajopt``.
"""
from __future__ import annotations

from .config import CleanConfig
from .pipeline import clean
from .problem import Problem, Term, build_problem
from .result import SOLVER_NAME, STATUSES, CleanResult, SolveStats
from .solver import SolveReport, SolverOptions, solve

__all__ = ["clean", "CleanConfig", "CleanResult", "SolveStats", "STATUSES", "SOLVER_NAME", "Problem", "Term",
           "build_problem", "SolverOptions", "SolveReport", "solve"]
