"""``motionfix track MOTION``: PD tracking in PyBullet with a root helper wrench; how much help the motion needs."""
from __future__ import annotations

import json

from motionfix.app.flags import add_config_flags, apply_flags, config_flags

ORDER = 70


def add_parser(sub) -> None:
    p = sub.add_parser(
        "track", help="simulate PD tracking with a root helper wrench: the help needed as a share of body weight",
        description="Track a motion in PyBullet (stable PD on the joints, no learning) while a PD 'helper' wrench on "
                    "the root keeps the character on the reference. Prints the mean helper force as a share of body "
                    "weight (a physical-plausibility score: lower is better) and the mean helper torque.")
    p.add_argument("motion", help="motion file (any supported format) or example:NAME")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    from rl.config import TrackConfig

    add_config_flags(p.add_argument_group("tracking options (rl.TrackConfig; the simulation's are --env-OPTION)"),
                     TrackConfig)
    from ..inputs import add_reader_arguments

    add_reader_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from rl.config import TrackConfig
    from rl.track import track

    from ..inputs import read_input

    cfg = apply_flags(TrackConfig(), config_flags(TrackConfig), args)
    result = track(read_input(args.motion, args, "track"), cfg)
    d = result.as_dict()
    if args.json:
        print(json.dumps(d, indent=2))
        return 0
    print(f"helper force:   mean {d['mean_force_bw']:.3f} x body weight (max {d['max_force_bw']:.3f}; "
          f"body weight {d['body_weight_n']:.1f} N)")
    print(f"helper torque:  mean {d['mean_torque_bw_m']:.3f} x body weight x 1 m")
    print(f"tracking:       reward {d['reward_total']:.3f} (pose {d['reward_pose']:.3f}, velocity "
          f"{d['reward_velocity']:.3f}, end effectors {d['reward_end_effector']:.3f}, CoM {d['reward_com']:.3f}); "
          f"root off by {d['root_position_error_m'] * 100:.1f} cm on average")
    print(f"contacts:       {d['non_foot_contacts']} control steps with a non-foot link on the ground")
    print(f"simulated:      {d['seconds']:.2f} s in {d['wall_seconds']:.2f} s")
    return 0
