"""``motionfix info FILE``: what a motion file holds."""
from __future__ import annotations

import json

import numpy as np

from ..inputs import add_reader_arguments

ORDER = 10


def add_parser(sub) -> None:
    p = sub.add_parser("info", help="summarise a motion file (frames, fps, joints, root path, foot heights)",
                       description="Print a summary of a motion file in any supported format.")
    p.add_argument("file", help="motion file (DeepMimic .txt, BVH, VIBE .pkl, SMPL/AMASS .npz, ...)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_reader_arguments(p)
    p.set_defaults(func=run)


def summarize(motion) -> dict:
    """The summary ``motionfix info`` prints, as a dict (lengths in metres, times in seconds)."""
    fk = motion.kinematics
    root = motion.root_position
    feet = fk.foot_points[..., 1]
    path = float(np.linalg.norm(np.diff(root[:, [0, 2]], axis=0), axis=1).sum()) if motion.n_frames > 1 else 0.0
    return {
        "source": motion.metadata.get("source"),
        "format": motion.metadata.get("format"),
        "skeleton": motion.skeleton.name,
        "frames": motion.n_frames,
        "fps": motion.fps,
        "duration_s": motion.duration,
        "loop": motion.loop,
        "joints": list(motion.skeleton.names),
        "root_path_length_m": path,
        "root_height_range_m": [float(root[:, 1].min()), float(root[:, 1].max())],
        "foot_height_min_m": float(feet.min()),
        "foot_height_max_m": float(feet.max()),
        "lowest_body_point_m": float(fk.lowest_points.min()),
        "mean_confidence": float(motion.confidence.mean()),
        "root": str(motion.metadata.get("root", "world")),
        "keypoints2d": sorted(motion.observations.keypoints2d),
        "assumptions": list(motion.metadata.get("assumptions", ())),
        "warnings": list(motion.metadata.get("warnings", ())),
    }


def _plain(v):
    return v.item() if hasattr(v, "item") else v


def run(args) -> int:
    from ..inputs import read_inputs

    inputs = read_inputs(args.file, args)
    if len(inputs) > 1:  # --track all
        docs = [{"track": _plain(i.track), **summarize(i.motion)} for i in inputs]
        if args.json:
            print(json.dumps(docs, indent=2))
        else:
            for d in docs:
                print(f"track {d['track']}: {d['frames']} frames at {d['fps']:.4g} fps, root path "
                      f"{d['root_path_length_m']:.3f} m, mean confidence {d['mean_confidence']:.3f}")
        return 0
    s = summarize(inputs[0].motion)
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    print(f"file:            {s['source']} ({s['format']})")
    print(f"skeleton:        {s['skeleton']} ({len(s['joints'])} joints: {', '.join(s['joints'])})")
    print(f"frames:          {s['frames']} at {s['fps']:.4g} fps = {s['duration_s']:.3f} s, loop {s['loop']}")
    print(f"root path:       {s['root_path_length_m']:.3f} m horizontal; root height "
          f"{s['root_height_range_m'][0]:.3f} to {s['root_height_range_m'][1]:.3f} m")
    print(f"foot height:     min {s['foot_height_min_m']:.3f} m, max {s['foot_height_max_m']:.3f} m "
          f"(lowest body point {s['lowest_body_point_m']:.3f} m)")
    print(f"confidence:      mean {s['mean_confidence']:.3f}")
    print(f"root:            {s['root']} (world: a trajectory to trust; camera, absent: recovered by the cleaner)")
    if s["keypoints2d"]:
        print(f"2D keypoints:    {len(s['keypoints2d'])} joints observed through a camera")
    for a in s["assumptions"]:
        print(f"assumption:      {a}")
    for w in s["warnings"]:
        print(f"warning:         {w}")
    return 0
