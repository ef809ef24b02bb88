"""Filter baselines with the optimizer's cleaner interface: each is a ``Motion -> Motion`` callable.

Every baseline filters the root position, the hinge angles and every quaternion track along time. Quaternions are made
hemisphere-consistent first (:func:`motionfix.rotations.continuous`: consecutive quaternions have a non-negative dot
product, so ``q`` and ``-q`` never alternate), filtered component-wise and renormalised. The filters:

* ``identity``: returns the motion unchanged (the noise floor of the bench).
* ``savgol``: Savitzky-Golay, window 31, polynomial order 2 (SmoothNet's classic baseline).
* ``gaussian``: Gaussian, sigma 3 frames (SmoothNet's baseline).
* ``one_euro_vibe``: One-Euro filter, ``min_cutoff=0.004``, ``beta=0.7``, time in frames (VIBE's ``--smooth``).
* ``one_euro_smoothnet``: One-Euro, ``min_cutoff=0.04``, ``beta=0.7`` (SmoothNet's evaluation setting).
* ``butterworth``: zero-phase Butterworth low-pass, 3 Hz, order 4 (Blender's smoothing), forward-backward.

Short clips: Savitzky-Golay shrinks its window to the largest odd length <= the clip (and its order below that);
Butterworth shrinks its padding; a clip too short for any filtering (under 3 frames), or a Butterworth cutoff at or
above Nyquist, is returned unchanged. Each adaptation is recorded in ``metadata["assumptions"]``.

The One-Euro filter (Casiez et al. 2012) is causal and recursive: its speed estimate is the difference between the new
sample and the previous *filtered* value, part of the filter's definition rather than a derivative of the signal, so it
does not go through :mod:`motionfix.derivatives`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from . import rotations as rot
from .motion import Motion

__all__ = ["Cleaner", "BASELINES", "identity", "savgol", "gaussian", "one_euro", "butterworth", "filter_motion",
           "get_baseline"]

#: A cleaner: takes a motion, returns the cleaned motion (same skeleton, frames and fps).
Cleaner = Callable[[Motion], Motion]


def filter_motion(motion: Motion, signal_filter: Callable[[np.ndarray], np.ndarray], note: str,
                  tracks=None) -> Motion:
    """Apply ``signal_filter`` ((T, D) -> (T, D), along axis 0, each column on its own) to every pose track of
    ``motion`` (or only to the tracks named in ``tracks``: ``"root_position"``, ``"root_rotation"`` and joint names,
    as in ``Skeleton.pose_layout``; the others are left as they are).

    Root positions and revolute angles are filtered as they are; quaternions (root and spherical joints) are made
    hemisphere-consistent, filtered component-wise and renormalised. All chosen tracks go through one call, side by
    side (a filter's per-call set-up, e.g. Butterworth's initial conditions, is paid once). ``note`` is appended to
    the motion's ``metadata["processing"]``.
    """
    tracks_in = {"root_position": np.asarray(motion.root_position), "root_rotation": np.asarray(motion.root_rotation),
                 **{name: np.asarray(v) for name, v in motion.joint_rotations.items()}}
    chosen = [name for name in tracks_in if tracks is None or name in tracks]
    quaternion = {name: name != "root_position" and tracks_in[name].ndim == 2 for name in chosen}
    columns = [rot.continuous(tracks_in[name], axis=0) if quaternion[name] else tracks_in[name].reshape(len(
        tracks_in[name]), -1) for name in chosen]
    filtered = dict(tracks_in)
    if columns:
        out = signal_filter(np.concatenate(columns, axis=1))
        start = 0
        for name, col in zip(chosen, columns):
            f = out[:, start:start + col.shape[1]]
            start += col.shape[1]
            if quaternion[name]:
                unit, norms = rot.normalize(f)
                # a filtered quaternion can only vanish if its neighbours cancel, which continuity excludes; guard
                f = np.where(norms[:, None] > 1e-9, unit, tracks_in[name])
            filtered[name] = f.reshape(tracks_in[name].shape)
    result = motion.replace(root_position=filtered["root_position"], root_rotation=filtered["root_rotation"],
                            joint_rotations={name: filtered[name] for name in motion.joint_rotations})
    return result.with_note("processing", note)


def identity(motion: Motion) -> Motion:
    """The motion unchanged."""
    return motion


def savgol(motion: Motion, window: int = 31, order: int = 2) -> Motion:
    """Savitzky-Golay filter (``scipy.signal.savgol_filter``, ``mode="interp"``): window in frames (odd), order."""
    from scipy.signal import savgol_filter

    if window < 1 or order < 0:
        raise ValueError(f"savgol needs window >= 1 and order >= 0, got window={window}, order={order}")
    n = motion.n_frames
    w = min(int(window), n if n % 2 == 1 else n - 1)
    if w % 2 == 0:
        w -= 1
    if w < 3:
        return motion.with_note("assumptions", f"savgol: clip of {n} frames too short to filter; left unchanged")
    o = min(int(order), w - 1)
    out = filter_motion(motion, lambda x: savgol_filter(x, w, o, axis=0, mode="interp"),
                        f"savgol(window={w}, order={o})")
    if w != window or o != order:
        out = out.with_note("assumptions", f"savgol: window {window} -> {w}, order {order} -> {o} for a {n}-frame clip")
    return out


def gaussian(motion: Motion, sigma: float = 3.0) -> Motion:
    """Gaussian filter, ``sigma`` in frames (``scipy.ndimage.gaussian_filter1d``, edges by reflection)."""
    from scipy.ndimage import gaussian_filter1d

    if not sigma > 0:
        raise ValueError(f"gaussian needs sigma > 0 frames, got {sigma}")
    if motion.n_frames < 3:
        return motion.with_note("assumptions", f"gaussian: clip of {motion.n_frames} frames left unchanged")
    return filter_motion(motion, lambda x: gaussian_filter1d(x, sigma, axis=0, mode="nearest"),
                         f"gaussian(sigma={sigma:g})")


def _one_euro(x: np.ndarray, min_cutoff: float, beta: float, d_cutoff: float = 1.0) -> np.ndarray:
    """One-Euro filter along axis 0 of (T, D) samples with unit time steps (frames), per component."""
    def alpha(cutoff):
        r = 2.0 * np.pi * cutoff
        return r / (r + 1.0)

    out = np.empty_like(x)
    out[0] = x[0]
    dx_hat = np.zeros_like(x[0])
    a_d = alpha(d_cutoff)
    for t in range(1, len(x)):
        dx = x[t] - out[t - 1]
        dx_hat = a_d * dx + (1.0 - a_d) * dx_hat
        a = alpha(min_cutoff + beta * np.abs(dx_hat))
        out[t] = a * x[t] + (1.0 - a) * out[t - 1]
    return out


def one_euro(motion: Motion, min_cutoff: float = 0.004, beta: float = 0.7, d_cutoff: float = 1.0) -> Motion:
    """One-Euro filter with time measured in frames, as VIBE's ``smooth_pose`` runs it (cutoffs in cycles/frame)."""
    if not (min_cutoff > 0 and beta >= 0 and d_cutoff > 0):
        raise ValueError(f"one_euro needs min_cutoff > 0, beta >= 0, d_cutoff > 0; got {min_cutoff}, {beta}, "
                         f"{d_cutoff}")
    return filter_motion(motion, lambda x: _one_euro(np.asarray(x, float), min_cutoff, beta, d_cutoff),
                         f"one_euro(min_cutoff={min_cutoff:g}, beta={beta:g})")


def butterworth(motion: Motion, cutoff_hz: float = 3.0, order: int = 4, tracks=None) -> Motion:
    """Zero-phase Butterworth low-pass (``scipy.signal.sosfiltfilt``), cutoff in Hz at the motion's fps, of every
    pose track or of those named in ``tracks`` (see :func:`filter_motion`)."""
    from scipy.signal import butter, sosfiltfilt

    if not (cutoff_hz > 0 and order >= 1):
        raise ValueError(f"butterworth needs cutoff_hz > 0 and order >= 1, got {cutoff_hz}, {order}")
    nyquist = 0.5 * motion.fps
    n = motion.n_frames
    if cutoff_hz >= nyquist:
        return motion.with_note("assumptions", f"butterworth: cutoff {cutoff_hz:g} Hz is at or above the Nyquist "
                                f"rate {nyquist:g} Hz of a {motion.fps:g} fps clip; left unchanged")
    if n < 3:
        return motion.with_note("assumptions", f"butterworth: clip of {n} frames left unchanged")
    sos = butter(int(order), cutoff_hz / nyquist, output="sos")
    default_pad = 3 * (2 * len(sos) + 1)
    pad = min(default_pad, n - 1)
    out = filter_motion(motion, lambda x: sosfiltfilt(sos, x, axis=0, padlen=pad),
                        f"butterworth(cutoff_hz={cutoff_hz:g}, order={order})", tracks)
    if pad != default_pad:
        out = out.with_note("assumptions", f"butterworth: edge padding {default_pad} -> {pad} frames for a "
                            f"{n}-frame clip")
    return out


@dataclass(frozen=True)
class _Baseline:
    """A named filter with fixed settings (callable as a cleaner)."""

    name: str
    function: Callable[..., Motion]
    settings: tuple[tuple[str, float], ...] = ()

    def __call__(self, motion: Motion) -> Motion:
        return self.function(motion, **dict(self.settings))

    def describe(self) -> str:
        args = ", ".join(f"{k}={v:g}" for k, v in self.settings)
        return f"{self.function.__name__}({args})"


#: name -> cleaner (``Motion -> Motion``) for every baseline, with the settings the literature uses.
BASELINES: dict[str, _Baseline] = {b.name: b for b in (
    _Baseline("identity", identity),
    _Baseline("savgol", savgol, (("window", 31), ("order", 2))),
    _Baseline("gaussian", gaussian, (("sigma", 3.0),)),
    _Baseline("one_euro_vibe", one_euro, (("min_cutoff", 0.004), ("beta", 0.7))),
    _Baseline("one_euro_smoothnet", one_euro, (("min_cutoff", 0.04), ("beta", 0.7))),
    _Baseline("butterworth", butterworth, (("cutoff_hz", 3.0), ("order", 4))),
)}


def get_baseline(name: str) -> Cleaner:
    """The baseline cleaner called ``name`` (raises ``KeyError`` naming the known ones)."""
    try:
        return BASELINES[name]
    except KeyError:
        raise KeyError(f"unknown baseline {name!r}; known: {', '.join(BASELINES)}") from None
