"""``motionfix imitate MOTION --steps N --out RUN``: train a PPO policy that imitates a motion in PyBullet."""
from __future__ import annotations

import argparse

ORDER = 80


def add_parser(sub) -> None:
    p = sub.add_parser(
        "imitate", help="train a DeepMimic-style policy (PPO) that imitates the motion in PyBullet",
        description="Reinforcement learning of a controller that makes the simulated DeepMimic humanoid imitate "
                    "the motion (240 Hz stable PD, 30 Hz policy, the DeepMimic reward). Writes a run folder with "
                    "config.json, checkpoint.pt, log.csv, log.json and learning_curve.png.")
    p.add_argument("motion", help="reference motion file or example:NAME (with --clean: the estimate to clean first)")
    p.add_argument("--clean", action="store_true",
                   help="clean the motion first (motionfix clean's defaults, or --clean-config) and train on the "
                        "result; RUN then holds cleaned.txt with its config, summary and quality report")
    p.add_argument("--clean-config", default=None, metavar="FILE", help="with --clean: the clean configuration file")
    p.add_argument("--frames", type=int, nargs=2, default=None, metavar=("START", "STOP"),
                   help="imitate frames START..STOP-1 of the motion only")
    p.add_argument("--steps", type=int, default=100_000, help="environment steps to train for (default 100000)")
    p.add_argument("--out", required=True, help="run folder to create (or to continue with --resume)")
    p.add_argument("--envs", type=int, default=None, help="parallel environments (default: the number of cores)")
    p.add_argument("--rollout", type=int, default=None,
                   help="steps per environment per update (default: PPOConfig.imitation()'s, 2048)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--episode-seconds", type=float, default=10.0, help="episode time limit, s (default 10)")
    p.add_argument("--absolute-actions", action="store_true",
                   help="actions are absolute PD targets (default: residuals on the reference pose)")
    # the defaults are the long learning benchmark's recipe (benchmarks/rl_long.md, PPOConfig.imitation): with
    # DeepMimic's zero target velocities and a fixed step, episodes stayed at about 1 s
    p.add_argument("--velocity-targets", action=argparse.BooleanOptionalAction, default=True,
                   help="PD target velocities from the reference (feed-forward; default) or 0 (DeepMimic's, "
                        "--no-velocity-targets)")
    p.add_argument("--desired-kl", type=float, default=None,
                   help="adapt PPO's step size to keep each update's KL near this value (default: "
                        "PPOConfig.imitation()'s, 0.03; 0: a fixed step, linearly annealed)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    from ..inputs import add_reader_arguments

    add_reader_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    import os

    from motionfix.progress import Progress
    from rl.config import EnvConfig, PPOConfig
    from rl.imitate import imitate

    if args.steps < 1:
        raise ValueError(f"--steps must be >= 1, got {args.steps}")
    if args.desired_kl is not None and not args.desired_kl >= 0:
        raise ValueError(f"--desired-kl must be >= 0 (0: a fixed step), got {args.desired_kl}")
    envs = args.envs or max(1, os.cpu_count() or 1)
    recipe = PPOConfig.imitation()
    rollout = recipe.rollout_steps if args.rollout is None else args.rollout
    desired_kl = recipe.desired_kl if args.desired_kl is None else (args.desired_kl or None)
    ppo = PPOConfig.imitation(total_steps=args.steps, num_envs=envs, rollout_steps=rollout, seed=args.seed,
                              minibatches=_minibatches(envs * rollout), desired_kl=desired_kl)
    env = EnvConfig(episode_seconds=args.episode_seconds, residual_actions=not args.absolute_actions,
                    velocity_targets=args.velocity_targets)
    from ..inputs import read_input
    from ..imitation import imitate_estimate

    if args.clean_config and not args.clean:
        raise ValueError("--clean-config configures --clean: give both")
    clean_config = None
    if args.clean_config:
        from trajopt import CleanConfig

        clean_config = CleanConfig.load(args.clean_config)
    # a resumed --clean run goes on with the reference it holds; a plain run checks the motion against it
    motion = None if (args.resume and args.clean) else read_input(args.motion, args, "imitate")
    with Progress(ppo.num_updates * ppo.batch_size, "imitating") as bar:
        def show(row):
            bar.update(completed=row["global_step"],
                       info=f"return {row['mean_return']:.2f}  episode {row['mean_length_s']:.2f} s  "
                            f"reward/step {row['step_reward']:.3f}")
        if args.clean or args.frames:
            result = imitate_estimate(motion, args.out, clean=args.clean, frames=args.frames,
                                      clean_config=clean_config, env_config=env, ppo_config=ppo,
                                      resume=args.resume, callback=show)
        else:
            result = imitate(motion, args.out, env, ppo, resume=args.resume, callback=show)
    final = result.final
    print(f"{result.out_dir}: {result.global_step} steps in {result.seconds:.0f} s; last update: mean return "
          f"{final.get('mean_return', float('nan')):.2f}, mean episode {final.get('mean_length_s', float('nan')):.2f}"
          f" s, pose reward {final.get('reward_pose', float('nan')):.3f}")
    return 0


def _minibatches(batch: int) -> int:
    """Minibatches of about 256 samples (DeepMimic's size) that divide the batch."""
    n = max(1, batch // 256)
    while batch % n:
        n -= 1
    return n
