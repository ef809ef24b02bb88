"""Read the summary ``motionfix clean`` writes beside its output (``OUT.clean.json``), for ``motionfix report``.

A motion file keeps no solver information (DeepMimic's format holds frames only), so ``motionfix report IN OUT`` reads
``OUT.clean.json`` when it is there: the solver's status, iterations, time, constraint violations, objective terms and
warnings, and the contact schedule and ground the cleaner used, so the report scores both motions with them.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from ..errors import FormatError

__all__ = ["SavedClean", "load_clean_summary", "summary_path_for"]


@dataclass(frozen=True)
class SavedClean:
    """A clean's result as read back from its summary file; the report reads it like a ``trajopt.CleanResult``.

    Attributes:
        status: ``"converged"``, ``"iteration_limit"``, ``"infeasible"`` or ``"failed"``.
        stats: solver statistics (solver, iterations, seconds, windows, window status, tolerance, violations).
        objective: term name -> value at the solution.
        warnings: what the cleaner warned about.
        contacts: the :class:`~motionfix.contacts.ContactSchedule` it used (``None`` if not recorded).
        ground: the :class:`~motionfix.ground.PlaneGround` it used (``None`` if not a plane).
        input_moved: the cleaner moved the input so that the ground it fitted became the floor ``y = 0`` (the CLI
            does this unless ``--ground-height`` or ``--no-place-on-floor`` is given).
        source: the summary file.
        dynamics_summary: the dynamics stage's own summary (``"dynamics"`` in the file: status, its residual), or
            ``None``; :func:`motionfix.figures.compute` reports it as ``dynamics_stage``.
        figures: the shared figures the clean wrote (``"figures"``, :meth:`motionfix.figures.Figures.to_json`), or
            ``None`` for a summary written before they existed. The report recomputes them with the same function
            from the files (equal up to the motion file's rounding).
    """

    status: str
    stats: Mapping[str, Any]
    objective: Mapping[str, float]
    warnings: tuple[str, ...]
    contacts: Any
    ground: Any
    input_moved: bool
    source: str
    dynamics: Any = None
    motion: Any = None
    assumptions: tuple[str, ...] = field(default=())
    dynamics_summary: Mapping[str, Any] | None = None
    figures: Mapping[str, Any] | None = None


def summary_path_for(output: str | Path) -> Path:
    """Where ``motionfix clean -o OUTPUT`` writes its summary: ``OUTPUT.clean.json``."""
    p = Path(output)
    return p.with_name(p.name + ".clean.json")


def load_clean_summary(path: str | Path, n_frames: int) -> SavedClean:
    """Read ``OUT.clean.json``; ``n_frames`` is the cleaned motion's length (the contact schedule must match).

    Raises ``FileNotFoundError``, or :class:`~motionfix.errors.FormatError` naming the file and field.
    """
    from ..contacts import ContactSchedule
    from ..fileio import check_input_file
    from ..ground import PlaneGround

    p = check_input_file(path)
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise FormatError(p, f"invalid JSON: {e}") from None
    if not isinstance(d, dict):
        raise FormatError(p, "expected a JSON object (the summary `motionfix clean` writes)")
    status = d.get("status")
    if status not in ("converged", "iteration_limit", "infeasible", "failed"):
        raise FormatError(p, f"unknown clean status {status!r}", field="status")
    stats = {k: d[k] for k in ("solver", "iterations", "seconds", "windows", "window_status", "constraint_tolerance",
                               "constraint_violations") if k in d}
    objective = d.get("objective") or {}
    if not isinstance(objective, dict) or not all(isinstance(v, (int, float)) for v in objective.values()):
        raise FormatError(p, "objective must map term names to numbers", field="objective")
    contacts = None
    c = d.get("contacts")
    if c:
        try:
            if int(c["n_frames"]) != n_frames:
                raise FormatError(p, f"the contact schedule has {c['n_frames']} frames, the cleaned motion "
                                     f"{n_frames}: is this the summary of another clean?", field="contacts.n_frames")
            contacts = ContactSchedule.from_intervals(tuple(c["points"]), n_frames, c["intervals"],
                                                      source=f"{c.get('source', 'given')} (from {p.name})")
        except (KeyError, TypeError, ValueError) as e:
            if isinstance(e, FormatError):
                raise
            raise FormatError(p, f"invalid contact schedule: {e}", field="contacts") from None
    ground = None
    g = d.get("ground")
    if isinstance(g, dict) and g.get("kind") == "plane":
        try:
            ground = PlaneGround(g["point"], g["normal"])
        except (KeyError, TypeError, ValueError) as e:
            raise FormatError(p, f"invalid ground plane: {e}", field="ground") from None
    config = d.get("config") or {}
    moved = bool(config.get("place_on_floor", False)) and config.get("ground_height") is None and (
        ground is not None and ground.is_level and abs(ground.level_height) < 1e-12)
    dyn = d.get("dynamics")
    figs = d.get("figures")
    return SavedClean(status=status, stats=stats, objective={k: float(v) for k, v in objective.items()},
                      warnings=tuple(str(w) for w in d.get("warnings", ()) or ()), contacts=contacts, ground=ground,
                      input_moved=moved, source=str(p),
                      assumptions=(f"solver information, contacts and ground read from {p.name}",),
                      dynamics_summary=dyn if isinstance(dyn, dict) else None,
                      figures=figs if isinstance(figs, dict) else None)
