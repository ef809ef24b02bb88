"""Imitation references from real estimator output, raw and cleaned (issue 30), and the library function behind
``motionfix imitate ESTIMATE --clean --steps N --out RUN``.

A *raw* reference is the estimate as its reader gives it (retargeted onto the DeepMimic humanoid), moved vertically so
that the ground fitted to its own stance points is the floor ``y = 0`` (:func:`place_on_floor`, the same placement
``trajopt.clean`` applies before it cleans), and nothing else. A *cleaned* reference is ``trajopt.clean`` of the
estimate with the default :class:`trajopt.CleanConfig` (``motionfix clean``'s defaults). Both are cut to the same frame
range first (:data:`CLIPS`), so that they differ by the clean alone.

The library functions (:func:`place_on_floor`, :func:`clean_reference`, :func:`imitate_estimate`) live in
:mod:`motionfix.app.imitation`; this module holds the benchmark's clip set and re-exports them.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path


import motionfix as mf
from motionfix import Motion
from motionfix.app.imitation import clean_reference, imitate_estimate, place_on_floor
from motionfix.arrays import json_default
from motionfix.fileio import atomic_write

__all__ = ["Clip", "CLIPS", "DATA", "place_on_floor", "load_clip", "clean_reference", "build_references",
           "imitate_estimate"]

#: The shared third-party data folder (``/work/shared/data/README.md``).
DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


@dataclass(frozen=True)
class Clip:
    """A real estimate to imitate.

    Attributes:
        name: short name (run folders are ``NAME_raw`` and ``NAME_cleaned``).
        path: the estimator's file, relative to :data:`DATA`.
        frames: ``(start, stop)`` frame range of the source (``None``: the whole clip).
        why: what the clip is and why it is in the set.
    """

    name: str
    path: str
    frames: tuple[int, int] | None = None
    why: str = ""


#: The set of issue 30: world-grounded real estimates (the root's path and height come from the estimator, so no
#: root recovery is needed), 2-8 s each, chosen to span the skills the cleaner must fix for physics: a jump with
#: flight and a hard landing, fast arm motion on planted feet, locomotion with foot contacts switching, a squat
#: (slow, large knee and hip flexion) and a dance (turns and steps, estimated frame by frame).
CLIPS: dict[str, Clip] = {c.name: c for c in (
    Clip("kobe", "asap_tram_smpl/video_Kobe_level1_amass.npz", None,
         "TRAM on a basketball video: run-up and a jump shot (flight 0.4 m high), unfiltered estimate, 4.1 s"),
    Clip("bolt", "asap_tram_smpl/video_Bolt_level1_amass.npz", None,
         "TRAM on Usain Bolt's celebration: arms swept and the lightning-bolt pose on planted feet, unfiltered "
         "estimate, 4.3 s"),
    Clip("walk", "asap_tram_smpl/video_walk_level1_filter_amass.npz", None,
         "TRAM on a walking person, smoothed by the ASAP authors (not foot-locked): 1.9 m of walking, 5.0 s"),
    Clip("squat", "asap_tram_smpl/video_squat_level1_filter_amass.npz", None,
         "TRAM on a squat, smoothed by the ASAP authors: deep knee flexion on both feet, 5.2 s"),
    Clip("dance", "video2bvh_dance/cxk.bvh", (360, 540),
         "OpenPose + VideoPose3D on a dance video (video2bvh's own BVH, root-relative: its root stays in place, so "
         "the raw feet slide, 9 mm/frame, and sink, up to 4 cm; the clean recovers the root): frames 360-540 of 900 (6.0 s: the clip's first fast "
         "turn, frames 390-450, between slower steps), unfiltered"),
)}


def load_clip(clip: Clip | str | Path, frames: tuple[int, int] | None = None) -> Motion:
    """The estimate of ``clip`` (a :class:`Clip`, a name in :data:`CLIPS`, or any file ``motionfix.load`` reads),
    cut to ``frames`` (default: the clip's range)."""
    if isinstance(clip, str) and clip in CLIPS:
        clip = CLIPS[clip]
    if isinstance(clip, Clip):
        motion = mf.load(DATA / clip.path)
        frames = frames or clip.frames
    else:
        motion = mf.load(clip)
    if frames is not None:
        start, stop = frames
        if not 0 <= start < stop <= motion.n_frames:
            raise ValueError(f"frames {start}:{stop} are outside the {motion.n_frames}-frame clip")
        motion = motion.slice(start, stop)
    return motion


def _code_version() -> str | None:
    """The commit of the checkout the references are built with, ``-dirty`` where the code (the four packages) has
    uncommitted changes; ``None`` outside a git checkout."""
    import subprocess

    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True,
                              timeout=10)
        changed = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", "motionfix", "trajopt", "rl",
                                  "data_formats"], cwd=root, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    commit = head.stdout.strip()
    return (commit + ("-dirty" if changed.returncode else "")) if commit else None


def build_references(clip: Clip | str, out_dir: str | Path, *, report: bool = True, force: bool = False) -> dict:
    """Write ``clip``'s raw and cleaned references into ``out_dir``: ``raw.txt`` (placed on the floor, nothing
    else), ``cleaned.txt`` with the clean's config, summary and report (:func:`clean_reference`), and
    ``reference.json`` (source, frame range, floor offset, clean status). Existing references are kept unless
    ``force``. Returns ``reference.json``'s content."""
    clip = CLIPS[clip] if isinstance(clip, str) else clip
    out = Path(out_dir)
    meta_path = out / "reference.json"
    if meta_path.exists() and (out / "raw.txt").exists() and (out / "cleaned.txt").exists() and not force:
        return json.loads(meta_path.read_text())
    out.mkdir(parents=True, exist_ok=True)
    code = _code_version()  # before this writes anything into the checkout
    motion = load_clip(clip)
    raw, placed = place_on_floor(motion)
    mf.save(raw, out / "raw.txt")
    _, summary = clean_reference(motion, out, name="cleaned", report=report)
    meta = {"name": clip.name, "source": clip.path, "frames": list(clip.frames) if clip.frames else None,
            "built_with": code,
            "n_frames": motion.n_frames, "fps": motion.fps, "seconds": motion.duration, "why": clip.why,
            "raw": {"floor_offset_m": placed["offset_m"], "notes": placed["notes"]},
            "cleaned": {k: summary.get(k) for k in ("status", "iterations", "seconds", "warnings", "notes")
                        if k in summary}}
    atomic_write(meta_path, json.dumps(meta, indent=2, default=json_default) + "\n")
    return meta
