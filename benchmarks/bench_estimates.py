"""Real estimates, no ground truth: label-free figures of the raw input, each baseline filter and ``trajopt.clean``.

For every shared real clip (the ASAP/TRAM SMPL estimates, the treadmill network output, video2bvh's dance BVH, and
the root-relative MHFormer and MotionBERT 3D keypoints, whose root the cleaner recovers),
:func:`motionfix.figures.score_estimate` scores the raw input, Butterworth, Savitzky-Golay (its best window),
Gaussian and One-Euro, and the cleaned motion on label-free skating, penetration, the dynamics residual with each
motion's own contacts and jitter, with the plausibility checks against the input; the verdict is that of
:func:`motionfix.figures.compute` (the report's). Target (issue 26): label-free skating, penetration and dynamics
residual at least 3x lower than the best filter's, and no verdict OK on a clip whose plausibility checks fail.

    python benchmarks/bench_estimates.py [--json benchmarks/bench_estimates.json] [--md benchmarks/bench_estimates.md]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"  # the shared/ folder beside the checkout
CLIPS = {
    "tram_squat": DATA / "asap_tram_smpl/video_squat_level1_filter_amass.npz",
    "tram_walk": DATA / "asap_tram_smpl/video_walk_level1_filter_amass.npz",
    "tram_jump_forward": DATA / "asap_tram_smpl/video_jump_forward_level1_filter_amass.npz",
    "tram_balance": DATA / "asap_tram_smpl/video_single_foot_balance_level1_filter_amass.npz",
    "tram_kick": DATA / "asap_tram_smpl/video_kick_level1_filter_amass.npz",
    "tram_kobe": DATA / "asap_tram_smpl/video_Kobe_level1_amass.npz",
    "tram_bolt": DATA / "asap_tram_smpl/video_Bolt_level1_amass.npz",
    "treadmill_raw": DATA / "openpose_treadmill/demo_video_1/raw.bvh",
    "video2bvh_dance": DATA / "video2bvh_dance/cxk.bvh",
    "mhformer_turn": DATA / "mhformer_turnbody/output_keypoints_3d.npz",
    "motionbert_cycling": DATA / "motionbert_cycling/X3D_unsmoothed.npy",
}


def main(argv=None) -> int:
    from motionfix.app.estimates import estimates_markdown, score_estimates

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default="benchmarks/bench_estimates.json")
    ap.add_argument("--md", default="benchmarks/bench_estimates.md")
    ap.add_argument("--clips", nargs="*", default=list(CLIPS))
    args = ap.parse_args(argv)
    out = score_estimates({name: CLIPS[name] for name in args.clips}, log=lambda line: print(line, flush=True))
    Path(args.json).write_text(json.dumps(out, indent=1, allow_nan=False) + "\n")
    Path(args.md).write_text("Written by `benchmarks/bench_estimates.py` (`motionfix.app.estimates`).\n\n"
                             + estimates_markdown(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
