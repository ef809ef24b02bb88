"""The cleaner's settings: :class:`CleanConfig`, a typed dataclass whose fields are ``motionfix clean``'s options.

Every weight is stated as a *scale* (sigma) in physical units: a term contributes ``(value / sigma)^2`` per residual,
so doubling a sigma quarters that term's influence. Configs round-trip through TOML and JSON (:meth:`CleanConfig.save`,
:meth:`CleanConfig.load`).
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any, Mapping

__all__ = ["CleanConfig"]


@dataclass(frozen=True)
class CleanConfig:
    """Settings of :func:`trajopt.clean` (SI units: metres, radians, seconds).

    Data fidelity (robust Huber loss beyond ``huber`` sigmas, weighted by per-frame confidence; gaps weigh 0):
        rotation_sigma: geodesic deviation from the input joint rotations, rad.
        root_rotation_sigma: geodesic deviation from the input root orientation, rad.
        twist_sigma: deviation of a spherical joint about its own bone axis (weakly observed), rad.
        translation_sigma: deviation from the input root position, m.
        point_sigma: deviation from observed 3D joint positions (``motion.observations.points3d``), m.
        keypoint_sigma: reprojection error of observed 2D keypoints through the observation camera, px.
        huber: robust-loss threshold in sigmas (residuals beyond it count linearly).
        regularization: weight of a confidence-independent pull towards the input, relative to the fidelity terms
            (keeps frames with zero confidence well posed).
    Smoothness (second and third differences, over every joint, link centre of mass and foot point):
        accel_sigma: acceleration scale of body points, m/s^2.
        jerk_sigma: jerk scale of body points, m/s^3 (0 disables the jerk term).
        hinge_accel_sigma: angular acceleration scale of hinge (knee, elbow) angles, rad/s^2.
    Constraints (augmented Lagrangian; satisfied to ``constraint_tolerance``):
        stance: stance points stay fixed in the world during each contact interval.
        ground_contact: stance points lie on the ground during contact.
        flat_contact: with ``ground_contact``, the two sole corners at a stance point's heel or toe edge are
            constrained too: the edge keeps the sideways tilt it has in the low-pass reference, its lower corner on
            the ground (a foot in contact rests on its sole edge, not on a corner pushed into the floor).
        penetration: no collision shape goes below the ground (by more than ``penetration_margin``, m).
        joint_limits: hinge angles within their URDF limits.
        constraint_tolerance: largest allowed violation of the stance and ground-contact equalities, m.
        inequality_tolerance: largest allowed penetration (m) or joint-limit excess (rad).
    Ground and contacts:
        ground_height: a known level floor height, m (``None``: estimate it from stance points).
        place_on_floor: with an estimated level ground, move the input vertically so that its ground is the floor
            ``y = 0`` (sunk or floating input lands on the floor).
        contact_height: a foot point may enter contact below this height above the ground, m (leaves it above 1.7x).
        contact_speed: ... and below this speed, m/s (leaves it above 1.7x); estimates jitter, so this is higher than
            for mocap.
        max_stance_slide: detected contact intervals whose point slides farther than this (m, in the low-pass
            reference) are dropped (0 keeps them all).
        soft_stance_sigma: horizontal speed scale (m/s) of a soft lock on foot points that are likely in contact but
            not labelled so (0 disables): the likelihood is 1 on the ground at rest and falls linearly to 0 at
            ``soft_stance_height`` (m) above the ground and at ``soft_stance_speed`` (m/s), in the low-pass reference.
        flight_fall: a detected flight (no foot contact, no body link on the ground, at least 0.15 s) whose CoM
            falls with less than this share of g is a stance the height threshold missed (a floating estimate): it
            is detected again relative to the lowest foot point (:func:`motionfix.contacts.restore_missed_stance`;
            0 disables).
        contacts_file: JSON/TOML file of contact overrides (see :func:`motionfix.contacts.apply_overrides`).
    Root recovery (:mod:`motionfix.root`, issue #26):
        recover_root: where the input's root translation is not evidence (metadata ``"root"`` is ``"absent"``, a
            3D-keypoint lifter's constant height, or ``"camera"``), replace it first by the one contacts, the ground
            and gravity imply (:func:`motionfix.root.recover_root`); without contact evidence, clean without ground
            contact and warn.
    Dynamics (the physically consistent stage after the kinematic solve, :mod:`trajopt.dynamics`):
        dynamics: run it (``--no-dynamics`` skips it).
        friction: friction coefficient of the contact pyramids.
        dynamics_time_limit: wall-clock limit of the stage, s (the best motion so far is kept when it is hit).
        terrain: terrain mesh file (OBJ, STL, PLY, GLB) to use as the ground (:class:`trajopt.terrain.MeshGround`).
    Reference (a zero-phase Butterworth low-pass of the input, :func:`motionfix.baselines.butterworth`):
        reference_cutoff_hz: its cutoff, Hz (0: no reference). Contacts are detected on it, the solve starts from
            it, and input rotations farther than ``outlier_rad`` from it are outliers.
        reference_acceleration: the smoothness terms penalise accelerations *beyond* the reference's (its
            high-frequency part), not all acceleration, so fast real motion (flips, kicks) is not flattened.
        outlier_rad: a joint's input rotation deviating from the reference by more than this (rad) gets no fidelity
            weight in that frame (0 disables). Such frames (found against a first low-pass, and the frames between
            two of them at most 12 frames apart) are bridged from their neighbours before the reference is filtered
            again, so that a wild limb is not smeared into the frames around it (on the tiled 600-frame noisy walk
            a wild hip had hidden a stance from contact detection).
    Solver:
        max_iterations: Gauss-Newton iterations per window.
        window: frames per window (long clips are solved in windows with anchored, blended overlaps).
        overlap: frames shared by consecutive windows.
    """

    rotation_sigma: float = 0.1
    root_rotation_sigma: float = 0.05
    twist_sigma: float = 0.05
    translation_sigma: float = 0.03
    point_sigma: float = 0.02
    keypoint_sigma: float = 8.0
    huber: float = 2.0
    regularization: float = 1e-3
    accel_sigma: float = 25.0
    jerk_sigma: float = 0.0
    hinge_accel_sigma: float = 400.0
    stance: bool = True
    ground_contact: bool = True
    flat_contact: bool = True
    penetration: bool = True
    joint_limits: bool = True
    constraint_tolerance: float = 5e-6
    inequality_tolerance: float = 1e-3
    penetration_margin: float = 0.0
    ground_height: float | None = None
    place_on_floor: bool = True
    contact_height: float = 0.035
    contact_speed: float = 1.0
    max_stance_slide: float = 0.0
    soft_stance_sigma: float = 0.1
    soft_stance_height: float = 0.08
    soft_stance_speed: float = 1.5
    flight_fall: float = 1.0 / 3.0
    contacts_file: str | None = None
    recover_root: bool = True
    dynamics: bool = True
    friction: float = 0.8
    dynamics_time_limit: float = 30.0
    terrain: str | None = None
    reference_cutoff_hz: float = 3.0
    reference_acceleration: bool = True
    outlier_rad: float = 0.6
    max_iterations: int = 400
    window: int = 300
    overlap: int = 30

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("ground_height", "contacts_file", "terrain") or isinstance(v, bool):
                continue
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"CleanConfig.{f.name} must be a finite number, got {v!r}")
        positive = ("rotation_sigma", "root_rotation_sigma", "twist_sigma", "translation_sigma", "point_sigma",
                    "keypoint_sigma", "huber", "accel_sigma", "hinge_accel_sigma", "constraint_tolerance", "contact_height",
                    "contact_speed", "soft_stance_height", "soft_stance_speed",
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

    # ---- (de)serialisation ----------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "config") -> "CleanConfig":
        """Build from a mapping; unknown keys and wrongly typed values raise ``ValueError`` naming them."""
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise ValueError(f"{source}: unknown clean options {unknown}; known: {', '.join(known)}")
        values = {}
        defaults = cls()
        for k, v in data.items():
            d = getattr(defaults, k)
            if isinstance(d, bool):
                if not isinstance(v, bool):
                    raise ValueError(f"{source}: option {k!r} must be true or false, got {v!r}")
            elif isinstance(d, int) and not isinstance(d, bool):
                if isinstance(v, bool) or not isinstance(v, (int, float)) or int(v) != v:
                    raise ValueError(f"{source}: option {k!r} must be an integer, got {v!r}")
                v = int(v)
            elif isinstance(d, float):
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise ValueError(f"{source}: option {k!r} must be a number, got {v!r}")
                v = float(v)
            elif k == "ground_height" and v is not None:
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise ValueError(f"{source}: option {k!r} must be a number, got {v!r}")
                v = float(v)
            elif k in ("contacts_file", "terrain") and v is not None and not isinstance(v, str):
                raise ValueError(f"{source}: option {k!r} must be a path string, got {v!r}")
            values[k] = v
        return cls(**values)

    def replace(self, **changes) -> "CleanConfig":
        return replace(self, **changes)

    def to_toml(self) -> str:
        """TOML text (options left at ``None`` are omitted, as TOML has no null)."""
        lines = ["# motionfix clean configuration (trajopt.CleanConfig)"]
        for k, v in self.to_dict().items():
            if v is None:
                continue
            if isinstance(v, bool):
                s = "true" if v else "false"
            elif isinstance(v, str):
                s = json.dumps(v)
            elif isinstance(v, float):
                s = repr(v)
            else:
                s = str(v)
            lines.append(f"{k} = {s}")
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
