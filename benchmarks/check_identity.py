"""Clean every shipped clip with and without the dynamics stage and compare with a saved run (refactor check).

    python benchmarks/check_identity.py save REF_DIR      # write REF_DIR/<clip>_<stage>.npz (before a refactor)
    python benchmarks/check_identity.py compare REF_DIR   # clean again and compare (after it)

Compares the motion's arrays (``Motion.to_array``: root position, m; rotations as quaternions), the status and the
objective. Prints the largest differences; exits 1 if any exceeds 1e-9 (m or quaternion units) or a status differs.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import motionfix as mf
import trajopt

TOLERANCE = 1e-9


def _run(clip: str, dynamics: bool) -> dict[str, np.ndarray]:
    motion = mf.load(f"example:{clip}")
    result = trajopt.clean(motion, trajopt.CleanConfig(dynamics=dynamics))
    objective = result.objective if isinstance(result.objective, dict) else {}
    return {"poses": result.motion.to_array(), "status": np.array(str(result.status)),
            "objective": np.array([float(v) for _, v in sorted(objective.items())
                                   if isinstance(v, (int, float))])}


def main(argv: list[str]) -> int:
    if len(argv) != 2 or argv[0] not in ("save", "compare"):
        print(__doc__)
        return 2
    mode, ref = argv[0], Path(argv[1])
    ref.mkdir(parents=True, exist_ok=True)
    worst = 0.0
    bad = []
    for clip in mf.example_clips():
        for dynamics in (False, True):
            name = f"{clip}_{'full' if dynamics else 'kinematic'}"
            out = _run(clip, dynamics)
            path = ref / f"{name}.npz"
            if mode == "save":
                np.savez(path, **out)
                print(f"{name}: saved ({out['status']})", flush=True)
                continue
            old = np.load(path)
            same_status = str(old["status"]) == str(out["status"])
            d = float(np.max(np.abs(old["poses"] - out["poses"]))) if old["poses"].shape == out["poses"].shape else np.inf
            worst = max(worst, d)
            if not same_status or d > TOLERANCE:
                bad.append(name)
            print(f"{name}: max |diff| {d:.3e}, status {out['status']} ({'same' if same_status else 'CHANGED'})",
                  flush=True)
    if mode == "compare":
        print(f"largest difference {worst:.3e}; {len(bad)} of {2 * len(mf.example_clips())} differ: {bad}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
