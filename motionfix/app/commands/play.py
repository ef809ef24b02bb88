"""``motionfix play RUN``: evaluate a trained imitation policy (episode length, reward terms, falls; optional video)."""
from __future__ import annotations

import json

ORDER = 81


def add_parser(sub) -> None:
    p = sub.add_parser(
        "play", help="evaluate a policy trained by `motionfix imitate` (episode length, reward terms, falls, video)",
        description="Run the policy of a run folder in PyBullet and report the mean episode length, the tracking "
                    "reward terms and the falls; optionally write a video of the first episode.")
    p.add_argument("run", help="run folder written by motionfix imitate")
    p.add_argument("--episodes", type=int, default=5, help="episodes to run (default 5)")
    p.add_argument("--stochastic", action="store_true", help="sample actions (default: the policy's mean)")
    p.add_argument("--random-start", action="store_true", help="start at random phases (default: frame 0)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--video", default=None, help="write the first episode as .mp4 (mp4v), .avi or .webm")
    p.add_argument("--beside-reference", action="store_true",
                   help="with --video: the reference's and the simulated character's skeletons side by side "
                        "(default: PyBullet's camera image)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    from rl.imitate import evaluate

    res = evaluate(args.run, args.episodes, deterministic=not args.stochastic, seed=args.seed,
                   random_start=args.random_start, video=args.video, beside_reference=args.beside_reference)
    d = res.as_dict()
    if args.json:
        print(json.dumps(d, indent=2))
        return 0
    print(f"episodes:       {d['episodes']}, mean length {d['mean_episode_seconds']:.2f} s, falls {d['falls']}")
    if d.get("mean_completed") is not None:
        print(f"clip completed: {100 * d['mean_completed']:.0f} % on average without a fall"
              + (" (every episode to the end)" if d.get("all_completed") else ""))
    print(f"return:         mean {d['mean_return']:.2f}")
    print(f"reward terms:   pose {d['reward_pose']:.3f}, velocity {d['reward_velocity']:.3f}, end effectors "
          f"{d['reward_end_effector']:.3f}, CoM {d['reward_com']:.3f} (means per step)")
    if d["video"]:
        print(f"video:          {d['video']}")
    return 0
