"""Per-frame foot-contact probabilities from an estimator (WHAM's contact head, GVHMR's static confidences, ...).

Such probabilities are *soft evidence* for :func:`motionfix.contacts.detect_contacts`: a foot point the estimator
is confident about may enter contact a little higher or faster than the geometric thresholds allow (it is then put
on the ground by the cleaner), and one the estimator clearly calls airborne does not enter contact however slow and
low it is (see :class:`ContactEvidence`).

File schema (``motionfix clean --contacts FILE``; JSON/TOML files are frame-range overrides instead):

* ``.csv``: a header row naming the columns, then one row per frame. Columns are foot points (``left_heel``,
  ``left_toe``, ``right_heel``, ``right_toe``) or feet (``left``, ``right``: both of that foot's points); an optional
  ``frame`` column gives the frame index of each row (rows may then be in any order, every frame exactly once).
  Other columns are an error.
* ``.npz``: one (T,) array per foot point or foot, named as the CSV columns.
* ``.npy``: a (T, 2) array with columns (left, right) or a (T, 4) array with columns (left_heel, left_toe,
  right_heel, right_toe).

Values are probabilities in [0, 1]; ``T`` must equal the motion's frame count.
"""
from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from .errors import FormatError

__all__ = ["ContactEvidence", "load_contact_probabilities", "expand_probabilities", "PROBABILITY_SUFFIXES"]

#: file suffixes read as probabilities (others are frame-range override files)
PROBABILITY_SUFFIXES = (".csv", ".npy", ".npz")

_NPY_COLUMNS = {2: ("left", "right"), 4: ("left_heel", "left_toe", "right_heel", "right_toe")}


@dataclass(frozen=True)
class ContactEvidence:
    """How estimator probabilities ``p`` combine with the geometric contact test.

    Attributes:
        enter: a point with ``p >= enter`` may enter contact below ``max_height`` and ``speed_off`` even where
            the geometric thresholds (``height_on``, ``speed_on``) say no.
        stay: a point in contact with ``p >= stay`` stays in contact below ``max_height``.
        veto: a point with ``p < veto`` is not in contact, whatever its height and speed.
        max_height: highest point above the ground the estimator may call in contact, m (farther up, the
            estimate is not trusted: a misdetection, not a floating foot).
    """

    enter: float = 0.7
    stay: float = 0.5
    veto: float = 0.2
    max_height: float = 0.15

    def __post_init__(self):
        if not 0.0 <= self.veto <= self.stay <= self.enter <= 1.0:
            raise ValueError(f"ContactEvidence: need 0 <= veto <= stay <= enter <= 1, got veto={self.veto}, "
                             f"stay={self.stay}, enter={self.enter}")
        if not (math.isfinite(self.max_height) and self.max_height > 0):
            raise ValueError(f"ContactEvidence.max_height must be positive, got {self.max_height}")


def expand_probabilities(columns: Mapping[str, np.ndarray], points: tuple[str, ...], n_frames: int,
                         source: str | Path = "contact probabilities") -> np.ndarray:
    """(T, P) probabilities over ``points`` from named columns (foot points or feet; see the module docstring).

    Points without a column get ``nan`` (no evidence). Raises ``FormatError`` for unknown names, wrong lengths,
    values outside [0, 1] and a point given twice (by its name and by its foot).
    """
    sides = {p.rsplit("_", 1)[0] for p in points}
    out = np.full((n_frames, len(points)), np.nan)
    given: dict[str, str] = {}
    for name, values in columns.items():
        v = np.asarray(values, float).reshape(-1)
        if name in points:
            targets = [name]
        elif name in sides:
            targets = [p for p in points if p.rsplit("_", 1)[0] == name]
        else:
            raise FormatError(source, f"unknown contact column {name!r}; use foot points "
                                      f"({', '.join(points)}) or feet ({', '.join(sorted(sides))})", field=name)
        if v.shape[0] != n_frames:
            raise FormatError(source, f"{v.shape[0]} values for a {n_frames}-frame motion", field=name)
        if not np.all(np.isfinite(v)) or np.any((v < 0) | (v > 1)):
            bad = v[~(np.isfinite(v) & (v >= 0) & (v <= 1))][0]
            raise FormatError(source, f"contact probabilities must be in [0, 1], got {bad!r}", field=name)
        for t in targets:
            if t in given:
                raise FormatError(source, f"point {t!r} given twice (by {given[t]!r} and {name!r})", field=name)
            given[t] = name
            out[:, points.index(t)] = v
    out.setflags(write=False)
    return out


def _read_csv(p: Path) -> dict[str, np.ndarray]:
    text = p.read_text(encoding="utf-8")
    rows = list(csv.reader(io.StringIO(text)))
    rows = [r for r in rows if any(c.strip() for c in r)]
    if len(rows) < 2:
        raise FormatError(p, "a contact CSV needs a header row and at least one frame", field="header")
    header = [c.strip() for c in rows[0]]
    if len(set(header)) != len(header):
        raise FormatError(p, f"repeated column names in {header}", field="header")
    values = np.empty((len(rows) - 1, len(header)))
    for i, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise FormatError(p, f"line {i} has {len(row)} values for {len(header)} columns", field=f"line {i}")
        try:
            values[i - 2] = [float(c) for c in row]
        except ValueError:
            raise FormatError(p, f"line {i}: not a number in {row}", field=f"line {i}") from None
    cols = {h: values[:, j] for j, h in enumerate(header)}
    if "frame" in cols:
        frames = cols.pop("frame")
        order = np.argsort(frames, kind="stable")
        if not np.array_equal(frames[order], np.arange(len(frames))):
            raise FormatError(p, "the frame column must hold every frame 0..T-1 exactly once", field="frame")
        cols = {k: v[order] for k, v in cols.items()}
    return cols


def load_contact_probabilities(path: str | Path, points: tuple[str, ...], n_frames: int) -> np.ndarray:
    """Read a probability file (module docstring) as (T, P) probabilities over ``points`` (``nan``: no evidence).

    Raises:
        FileNotFoundError: no such file.
        FormatError: unreadable file, unknown columns, wrong frame count, values outside [0, 1].
    """
    from .fileio import check_input_file

    p = check_input_file(path)
    suffix = p.suffix.lower()
    if suffix == ".csv":
        cols = _read_csv(p)
    elif suffix == ".npz":
        try:
            with np.load(p, allow_pickle=False) as z:
                cols = {k: np.asarray(z[k]) for k in z.files}
        except (ValueError, OSError) as e:
            raise FormatError(p, f"cannot read contact probabilities: {e}") from None
    elif suffix == ".npy":
        try:
            a = np.load(p, allow_pickle=False)
        except (ValueError, OSError) as e:
            raise FormatError(p, f"cannot read contact probabilities: {e}") from None
        if a.ndim != 2 or a.shape[1] not in _NPY_COLUMNS:
            raise FormatError(p, f"a contact .npy must have shape (T, 2) or (T, 4), got {a.shape}", field="array")
        cols = {name: a[:, j] for j, name in enumerate(_NPY_COLUMNS[a.shape[1]])}
    else:
        raise FormatError(p, f"contact probabilities are read from {', '.join(PROBABILITY_SUFFIXES)} files")
    return expand_probabilities(cols, points, n_frames, p)
