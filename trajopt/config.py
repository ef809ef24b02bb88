"""The cleaner's settings: :class:`CleanConfig`, a typed dataclass whose fields are ``motionfix clean``'s options.

Every field is declared with :func:`motionfix.options.option` (its help text and unit live there; the command line
and the config file are generated from them). Every weight is stated as a *scale* (sigma) in physical units: a term
contributes ``(value / sigma)^2`` per residual, so doubling a sigma quarters that term's influence.

Two nested tables hold the stages' own settings: ``dynamics_options`` (a :class:`~trajopt.dynamics.DynamicsConfig`,
TOML table ``[dynamics_options]``) and ``solver`` (a :class:`~trajopt.solver.SolverOptions`, ``[solver]``). Four of
their fields are owned by top-level options, which set them and keep their meaning (:data:`DERIVED`):
``friction`` is the stage's ``mu``, ``dynamics_time_limit`` its ``time_limit``, ``inequality_tolerance`` its
``keep_depth``, and ``max_iterations`` the solver's ``max_iterations``; a table that names one of them is an error
naming the top-level option. Configs round-trip through TOML and JSON (:meth:`CleanConfig.save`,
:meth:`CleanConfig.load`); unknown keys, at the top level or in a table, raise ``ValueError`` naming them.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any, Mapping

from motionfix.options import option

from .dynamics.config import CLEAN_MAX_ACCEL_CHANGE, CLEAN_MAX_POSE_CHANGE, DynamicsConfig
from .solver import SolverOptions

__all__ = ["CleanConfig", "clean_dynamics_defaults", "DERIVED"]

#: table -> {nested field: the top-level option that sets it}
DERIVED: dict[str, dict[str, str]] = {
    "dynamics_options": {"mu": "friction", "time_limit": "dynamics_time_limit", "keep_depth": "inequality_tolerance"},
    "solver": {"max_iterations": "max_iterations"},
}
#: the nested tables and their types
_TABLES = {"dynamics_options": DynamicsConfig, "solver": SolverOptions}


def clean_dynamics_defaults() -> DynamicsConfig:
    """The dynamics stage's settings inside ``trajopt.clean`` before the top-level options are applied: the quality
    gate on (:data:`~trajopt.dynamics.CLEAN_MAX_POSE_CHANGE`, :data:`~trajopt.dynamics.CLEAN_MAX_ACCEL_CHANGE`) and
    rigid feet; the rest :class:`~trajopt.dynamics.DynamicsConfig`'s defaults."""
    return DynamicsConfig(max_pose_change=CLEAN_MAX_POSE_CHANGE, max_accel_change=CLEAN_MAX_ACCEL_CHANGE,
                          rigid_feet=True)


@dataclass(frozen=True)
class CleanConfig:
    """Settings of :func:`trajopt.clean` (SI units: metres, radians, seconds); each field's help is its
    :func:`~motionfix.options.option` declaration (:func:`motionfix.options.describe`).

    ``dynamics_options`` and ``solver`` always agree with the top-level options that own four of their fields
    (:data:`DERIVED`): construction (and :meth:`replace`) writes those in.

    Raises:
        ValueError: a field of the wrong type or out of its range, named with its value.
    """

    # ---- data fidelity (robust Huber loss beyond ``huber`` sigmas, weighted by per-frame confidence) ----
    rotation_sigma: float = option(0.1, "fidelity scale of joint rotations: geodesic deviation from the input",
                                   unit="rad")
    root_rotation_sigma: float = option(0.05, "fidelity scale of the root orientation: geodesic deviation from the "
                                              "input", unit="rad")
    twist_sigma: float = option(0.05, "fidelity scale of a spherical joint's twist about its own bone axis (weakly "
                                      "observed)", unit="rad")
    translation_sigma: float = option(0.03, "fidelity scale of the root position", unit="m")
    point_sigma: float = option(0.02, "fidelity scale of observed 3D joint positions (motion.observations.points3d)",
                                unit="m")
    keypoint_sigma: float = option(8.0, "fidelity scale of observed 2D keypoints: reprojection error through the "
                                        "observation camera", unit="px")
    huber: float = option(2.0, "robust-loss threshold in sigmas: residuals beyond it count linearly")
    regularization: float = option(1e-3, "weight of a confidence-independent pull towards the input, relative to the "
                                         "fidelity terms (keeps frames with zero confidence well posed)")
    # ---- smoothness (second and third differences of every joint, link CoM and foot point) ----
    accel_sigma: float = option(25.0, "acceleration scale of body points (smaller is smoother)", unit="m/s^2")
    jerk_sigma: float = option(0.0, "jerk scale of body points (0 disables the jerk term)", unit="m/s^3")
    hinge_accel_sigma: float = option(400.0, "angular acceleration scale of hinge angles (knees, elbows)",
                                      unit="rad/s^2")
    # ---- constraints (augmented Lagrangian) ----
    stance: bool = option(True, "keep stance points fixed in the world during each contact interval")
    ground_contact: bool = option(True, "keep stance points on the ground during contact")
    flat_contact: bool = option(True, "with ground_contact, also constrain the two sole corners at a stance point's "
                                      "heel or toe edge: the edge keeps the sideways tilt it has in the low-pass "
                                      "reference, its lower corner on the ground")
    penetration: bool = option(True, "keep every collision shape above the ground (by penetration_margin)")
    joint_limits: bool = option(True, "keep hinge angles within their URDF limits")
    constraint_tolerance: float = option(5e-6, "largest violation of the stance and ground-contact equalities "
                                               "accepted", unit="m")
    inequality_tolerance: float = option(1e-3, "largest penetration (m) or joint-limit excess (rad) accepted; also "
                                               "the depth up to which the dynamics stage leaves a stance foot where "
                                               "it is (its keep_depth)", unit="m or rad")
    penetration_margin: float = option(0.0, "clearance kept above the ground by the penetration constraint",
                                       unit="m")
    # ---- ground and contacts ----
    ground_height: float | None = option(None, "height of a known level floor (unset: the ground is estimated from "
                                               "stance points)", unit="m")
    place_on_floor: bool = option(True, "with an estimated level ground, move the input vertically so that its "
                                        "ground is the floor y = 0 (sunk or floating input lands on the floor)")
    contact_height: float = option(0.035, "a foot point may enter contact below this height above the ground "
                                          "(it leaves contact above 1.7 times it)", unit="m")
    contact_speed: float = option(1.0, "a foot point may enter contact below this speed (it leaves above 1.7 times "
                                       "it); higher than for mocap, as estimates jitter", unit="m/s")
    contact_swing: float = option(0.015, "a foot point is not in contact where its height above the ground times its "
                                         "speed (in the low-pass reference) exceeds this: lifted a little but "
                                         "moving, it is swinging (a slow walker's shuffling step; a large value "
                                         "disables)", unit="m^2/s")
    max_stance_slide: float = option(0.0, "detected contact intervals whose point slides farther than this in the "
                                          "low-pass reference are dropped (0 keeps them all)", unit="m")
    soft_stance_sigma: float = option(0.1, "horizontal speed scale of a soft lock on foot points likely in contact "
                                           "but not labelled so (0 disables)", unit="m/s")
    soft_stance_height: float = option(0.08, "height above the ground at which the soft lock's contact likelihood "
                                             "has fallen to 0", unit="m")
    soft_stance_speed: float = option(1.5, "speed at which the soft lock's contact likelihood has fallen to 0",
                                      unit="m/s")
    flight_fall: float = option(1.0 / 3.0, "a detected flight (no contact for at least 0.15 s) whose CoM falls with "
                                           "less than this share of g is a missed stance, detected again relative "
                                           "to the lowest foot point (0 disables)")
    contacts_file: str | None = option(
        None, "contact evidence file: JSON/TOML frame-range overrides ({\"contact\": {point: [[start, stop], ...]}, "
              "\"no_contact\": {...}}; point: left_heel, left_toe, right_heel, right_toe or a foot, left/right), or "
              "per-frame estimator contact probabilities in [0, 1] (.csv with a header naming foot points or feet "
              "and an optional frame column; .npz of named (T,) arrays; .npy (T, 2) left,right or (T, 4) left_heel, "
              "left_toe, right_heel, right_toe) used as soft evidence")
    recover_root: bool = option(True, "where the input's root translation is not evidence (metadata 'root' is "
                                      "'absent', a 3D-keypoint lifter's constant height, or 'camera', a fixed-depth "
                                      "root; or a root that never moves while the body does), first replace it by "
                                      "the one contacts, the ground and gravity imply (motionfix.root.recover_root); "
                                      "without contact evidence, clean without ground contact and warn")
    # ---- the dynamics stage (trajopt.dynamics) ----
    dynamics: bool = option(True, "run the physically consistent dynamics stage after the kinematic solve "
                                  "(--no-dynamics skips it)")
    friction: float = option(0.8, "friction coefficient of the contact pyramids in the dynamics stage (its mu)")
    dynamics_time_limit: float = option(30.0, "wall-clock limit of the dynamics stage, after which the best motion so "
                                              "far is kept (its time_limit)", unit="s")
    terrain: str | None = option(None, "terrain mesh file (OBJ, STL, PLY, GLB) to use as the ground "
                                       "(trajopt.terrain.MeshGround)")
    # ---- the low-pass reference (a zero-phase Butterworth of the input) ----
    reference_cutoff_hz: float = option(3.0, "cutoff of the low-pass reference that contacts are detected on, the "
                                             "solve starts from and outliers are found against (0: no reference)",
                                        unit="Hz")
    reference_acceleration: bool = option(True, "penalise accelerations beyond the reference's (its high-frequency "
                                                "part) instead of all acceleration, so fast real motion is not "
                                                "flattened")
    outlier_rad: float = option(0.6, "a joint rotation deviating from the reference by more than this gets no "
                                     "fidelity weight in that frame and is bridged from its neighbours (0 disables)",
                                unit="rad")
    # ---- the kinematic solver ----
    max_iterations: int = option(400, "Gauss-Newton iterations per window (the solver's max_iterations)")
    window: int = option(300, "frames per solver window (long clips are solved in windows with anchored, blended "
                              "overlaps)")
    overlap: int = option(30, "frames shared by consecutive windows")
    # ---- nested tables: every field of the stage's and the solver's settings ----
    dynamics_options: DynamicsConfig = option(
        help="settings of the dynamics stage ([dynamics_options] table; its mu, time_limit and keep_depth are the "
             "friction, dynamics_time_limit and inequality_tolerance options)",
        default_factory=lambda: clean_dynamics_defaults(), cli=False)
    solver: SolverOptions = option(
        help="settings of the kinematic solver ([solver] table; its max_iterations is the max_iterations option)",
        default_factory=SolverOptions, cli=False)

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in _TABLES:
                if not isinstance(v, _TABLES[f.name]):
                    raise ValueError(f"CleanConfig.{f.name} must be a {_TABLES[f.name].__name__}, got {v!r}")
                continue
            if f.name in ("ground_height", "contacts_file", "terrain") or isinstance(v, bool):
                continue
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"CleanConfig.{f.name} must be a finite number, got {v!r}")
        positive = ("rotation_sigma", "root_rotation_sigma", "twist_sigma", "translation_sigma", "point_sigma",
                    "keypoint_sigma", "huber", "accel_sigma", "hinge_accel_sigma", "constraint_tolerance", "contact_height",
                    "contact_speed", "contact_swing", "soft_stance_height", "soft_stance_speed",
                    "inequality_tolerance", "dynamics_time_limit")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"CleanConfig.{name} must be positive, got {getattr(self, name)}")
        if self.friction < 0:
            raise ValueError(f"CleanConfig.friction must be >= 0, got {self.friction}")
        for name in ("jerk_sigma", "regularization", "penetration_margin", "reference_cutoff_hz", "outlier_rad",
                     "max_stance_slide", "soft_stance_sigma"):
            if getattr(self, name) < 0:
                raise ValueError(f"CleanConfig.{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.flight_fall <= 1.0:
            raise ValueError(f"CleanConfig.flight_fall must be in [0, 1], got {self.flight_fall}")
        if self.max_iterations < 1:
            raise ValueError(f"CleanConfig.max_iterations must be >= 1, got {self.max_iterations}")
        if self.window < 20:
            raise ValueError(f"CleanConfig.window must be at least 20 frames, got {self.window}")
        if not 4 <= self.overlap < self.window // 2:
            raise ValueError(f"CleanConfig.overlap must be in [4, window/2), got {self.overlap}")
        if self.ground_height is not None and not math.isfinite(float(self.ground_height)):
            raise ValueError(f"CleanConfig.ground_height must be finite, got {self.ground_height}")
        for table, owned in DERIVED.items():  # the top-level options own these nested fields
            nested = getattr(self, table)
            changes = {k: type(getattr(nested, k))(getattr(self, top)) for k, top in owned.items()
                       if getattr(nested, k) != getattr(self, top)}
            if changes:
                object.__setattr__(self, table, replace(nested, **changes))

    # ---- (de)serialisation ----------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict: the top-level options, then each nested table without the fields a top-level option
        owns (:data:`DERIVED`); :meth:`from_dict` reads it back to an equal config."""
        out = asdict(self)
        for table, owned in DERIVED.items():
            d = out.pop(table)
            for k in owned:
                d.pop(k)
            out[table] = {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "config") -> "CleanConfig":
        """Build from a mapping (missing options take their defaults; a nested table starts from the defaults of its
        field). Unknown keys, table keys a top-level option owns, and wrongly typed values raise ``ValueError``
        naming the table and key."""
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise ValueError(f"{source}: unknown clean options {unknown}; known: {', '.join(known)}")
        values = {}
        defaults = cls()
        for k, v in data.items():
            if k in _TABLES:
                values[k] = _table_from_dict(k, getattr(defaults, k), v, source)
            else:
                values[k] = _value(source, f"option {k!r}", getattr(defaults, k), v,
                                   optional_float=k == "ground_height", path=k in ("contacts_file", "terrain"))
        return cls(**values)

    def replace(self, **changes) -> "CleanConfig":
        return replace(self, **changes)

    def to_toml(self) -> str:
        """TOML text: the top-level options, then the ``[dynamics_options]`` and ``[solver]`` tables (options left at
        ``None`` are omitted, as TOML has no null)."""
        d = self.to_dict()
        tables = {k: d.pop(k) for k in _TABLES}
        lines = ["# motionfix clean configuration (trajopt.CleanConfig)"]
        lines += _toml_lines(d)
        for name, table in tables.items():
            lines += ["", f"[{name}]"] + _toml_lines(table)
        return "\n".join(lines) + "\n"

    def save(self, path: str | Path) -> Path:
        """Write the config atomically as TOML (``.toml``) or JSON (any other extension)."""
        from motionfix.fileio import atomic_write

        p = Path(path)
        text = self.to_toml() if p.suffix.lower() == ".toml" else json.dumps(self.to_dict(), indent=2) + "\n"
        return atomic_write(p, text)

    @classmethod
    def load(cls, path: str | Path) -> "CleanConfig":
        """Read a TOML (``.toml``) or JSON config; missing options take their defaults."""
        from motionfix.errors import FormatError
        from motionfix.fileio import check_input_file

        p = check_input_file(path)
        text = p.read_text(encoding="utf-8")
        try:
            if p.suffix.lower() == ".toml":
                import tomllib

                data = tomllib.loads(text)
            else:
                data = json.loads(text)
        except Exception as e:  # noqa: BLE001 - any parse error is the user's file
            raise FormatError(p, f"cannot parse clean config: {e}") from None
        if not isinstance(data, dict):
            raise FormatError(p, "a clean config must be a table/object of options")
        return cls.from_dict(data, source=str(p))


def _table_from_dict(table: str, default, data, source: str):
    """The nested settings of ``table`` from its mapping ``data``, starting from ``default``; raises ``ValueError``
    for a non-mapping, an unknown key or a key a top-level option owns (naming the table and key)."""
    if not isinstance(data, Mapping):
        raise ValueError(f"{source}: [{table}] must be a table of options, got {data!r}")
    known = [f.name for f in fields(default)]
    for k in data:
        if k in DERIVED[table]:
            raise ValueError(f"{source}: [{table}] {k!r} is set by the top-level option {DERIVED[table][k]!r}; "
                             "set that instead")
        if k not in known:
            raise ValueError(f"{source}: unknown option {k!r} in the [{table}] table; known: "
                             f"{', '.join(n for n in known if n not in DERIVED[table])}")
    hints = {f.name: str(f.type) for f in fields(default)}
    values = {k: _value(source, f"[{table}] option {k!r}", getattr(default, k), v,
                        optional_float=getattr(default, k) is None and "float" in hints[k],
                        path=getattr(default, k) is None and "str" in hints[k])
              for k, v in data.items()}
    try:
        return replace(default, **values)
    except ValueError as e:
        raise ValueError(f"{source}: [{table}]: {e}") from None


def _value(source: str, what: str, default, v, *, optional_float: bool = False, path: bool = False):
    """``v`` checked (and converted) against the type of ``default``; ``ValueError`` naming ``what`` otherwise."""
    def number(x) -> bool:
        return isinstance(x, (int, float)) and not isinstance(x, bool)

    if isinstance(default, bool):
        if not isinstance(v, bool):
            raise ValueError(f"{source}: {what} must be true or false, got {v!r}")
    elif isinstance(default, int):
        if not number(v) or int(v) != v:
            raise ValueError(f"{source}: {what} must be an integer, got {v!r}")
        v = int(v)
    elif isinstance(default, float) or (optional_float and v is not None):
        if not number(v):
            raise ValueError(f"{source}: {what} must be a number, got {v!r}")
        v = float(v)
    elif isinstance(default, tuple):
        if not isinstance(v, (list, tuple)) or not all(number(a) for a in v):
            raise ValueError(f"{source}: {what} must be a list of numbers, got {v!r}")
        v = tuple(float(a) for a in v)
    elif (isinstance(default, str) or path) and v is not None and not isinstance(v, str):
        raise ValueError(f"{source}: {what} must be a {'path ' if path else ''}string, got {v!r}")
    return v


def _toml_lines(d: Mapping[str, Any]) -> list[str]:
    """``key = value`` lines of the scalars (and number lists) of ``d``; ``None`` values are omitted."""
    lines = []
    for k, v in d.items():
        if v is None:
            continue
        lines.append(f"{k} = {_toml_value(v)}")
    return lines


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf" if v < 0 else "nan")
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(a) for a in v) + "]"
    return str(v)
