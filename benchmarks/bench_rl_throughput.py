"""Environment throughput, side by side in one process and one run (control steps per second per core).

Compares, at the same 240 Hz simulation and 30 Hz policy on the walk clip:

* ``rl.ImitationEnv`` (motionfix): a full control step = PD targets, 8 stable-PD simulation steps, state read-back,
  DeepMimic observation, reward with all four terms, fall check; episodes reset on falls.
* PyBullet's own ``pybullet_envs.deep_mimic`` environment (``PyBulletDeepMimicEnv`` driven as its gym wrapper does:
  ``set_action``, 8 x ``update(1/240)``, ``calc_reward``, ``record_state``, ``is_episode_end``).
* the bare simulation: ``stepSimulation`` alone on the same humanoid (self-collision on, uncontrolled), expressed
  per control step (8 simulation steps); also with resets to the reference pose every second, and the physics floor
  (stable-PD command + step, no Python around it).

Targets: motionfix >= 1.5 x PyBullet's env, and >= 80 % of the bare simulation's rate.
Run: ``OMP_NUM_THREADS=1 python benchmarks/bench_rl_throughput.py`` (writes rl_throughput.md / .json beside it).
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import motionfix as mf  # noqa: E402
from motionfix.fileio import atomic_write  # noqa: E402
from rl.config import EnvConfig  # noqa: E402
from rl.env import ImitationEnv  # noqa: E402
from rl.sim import _quiet_stdout  # noqa: E402
from rl.pybullet_reference import import_pybullet_deepmimic  # noqa: E402

CHUNK = 250  # control steps per chunk
ROUNDS = 12  # chunks per subject, interleaved


class Timed:
    """A benchmark subject run in chunks, interleaved with the others so that load from other processes on the
    shared machine falls on all subjects alike; ``rate`` = units done / seconds spent in this subject's chunks."""

    def __init__(self, chunk):
        self.chunk = chunk
        self.seconds = 0.0
        self.units = 0

    def run(self, steps: int) -> None:
        t = time.perf_counter()
        self.units += self.chunk(steps)
        self.seconds += time.perf_counter() - t

    @property
    def rate(self) -> float:
        return self.units / self.seconds


PHYSICS_SECONDS = [0.0]  # time the motionfix env spends inside HumanoidSim.step (stable-PD commands + steps)


def motionfix_chunk(env: ImitationEnv):
    action = np.zeros(env.action_space.shape, dtype=np.float32)
    env.reset(seed=0)
    physics_step = env.sim.step

    def timed_step(n, before_step=None):
        t = time.perf_counter()
        physics_step(n, before_step)
        PHYSICS_SECONDS[0] += time.perf_counter() - t
    env.sim.step = timed_step

    def chunk(steps: int) -> int:
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
        return steps
    return chunk


def make_pybullet_env():
    import pybullet_data
    from pybullet_utils.arg_parser import ArgParser

    mod = import_pybullet_deepmimic("env.pybullet_deep_mimic_env")
    args = ArgParser()
    args.load_file(os.path.join(pybullet_data.getDataPath(), "args", "run_humanoid3d_walk_args.txt"))
    with contextlib.redirect_stdout(io.StringIO()), _quiet_stdout():
        env = mod.PyBulletDeepMimicEnv(args, enable_draw=False, time_step=1.0 / 240,
                                       init_strategy=mod.InitializationStrategy.RANDOM)
    return env


def pybullet_chunk(env):
    agent = -1
    action = -np.asarray(env.build_action_offset(agent))  # the gym wrapper's action 0, rescaled
    env.reset()

    def chunk(steps: int) -> int:  # the loop of pybullet_envs.deep_mimic.gym_env.HumanoidDeepBulletEnv.step
        for _ in range(steps):
            env.calc_reward(agent)
            env.set_action(agent, action)
            for _ in range(8):
                env.update(1.0 / 240)
            env.record_state(agent)
            if env.is_episode_end():
                env.reset()
        return steps
    return chunk


def bare_chunk(env: ImitationEnv, reset_every: int | None):
    """``stepSimulation`` alone (8 per control step), the humanoid uncontrolled; either never reset after the first
    pose (it collapses and lies on the ground: the issue's "bare simulation") or reset to the reference pose every
    ``reset_every`` simulation steps. Returns simulation steps."""
    import pybullet as pb

    env.reset_to_reference(0)
    c = env.sim.client
    count = [0]

    def chunk(steps: int) -> int:
        for _ in range(steps * 8):
            if reset_every and count[0] % reset_every == 0:
                env.reset_to_reference(0)
            pb.stepSimulation(physicsClientId=c)
            count[0] += 1
        return steps * 8
    return chunk


def pd_floor_chunk(env: ImitationEnv):
    """The physics floor of a control step: 8 x (stable-PD command + ``stepSimulation``), toward the reference pose,
    no Python around it; reset to the reference every simulated second. Returns simulation steps."""
    env.reset(options={"start": 0})
    sim = env.sim
    count = [0]

    def chunk(steps: int) -> int:
        for _ in range(steps):
            if count[0] % 30 == 0:
                env.reset(options={"start": 0})
            sim.step(8)
            count[0] += 1
        return steps * 8
    return chunk


def main() -> dict:
    walk = mf.load("example:walk")
    subjects = {
        "motionfix": Timed(motionfix_chunk(ImitationEnv(walk, EnvConfig()))),
        "pybullet_env": Timed(pybullet_chunk(make_pybullet_env())),
        "bare_sim_steps": Timed(bare_chunk(ImitationEnv(walk, EnvConfig()), None)),
        "bare_sim_steps_reset_1s": Timed(bare_chunk(ImitationEnv(walk, EnvConfig()), 240)),
        "stable_pd_sim_steps": Timed(pd_floor_chunk(ImitationEnv(walk, EnvConfig(random_start=False)))),
    }
    with contextlib.redirect_stdout(io.StringIO()):
        for _ in range(ROUNDS):
            for sub in subjects.values():
                sub.run(CHUNK)
    rate = {k: v.rate for k, v in subjects.items()}
    bare_ctrl = rate["bare_sim_steps"] / 8
    out = {
        "clip": "walk", "sim_hz": 240, "policy_hz": 30, "control_steps_per_subject": ROUNDS * CHUNK,
        "chunk": CHUNK, "rounds": ROUNDS,
        "motionfix_control_steps_per_s": round(rate["motionfix"], 1),
        "pybullet_env_control_steps_per_s": round(rate["pybullet_env"], 1),
        "bare_sim_steps_per_s": round(rate["bare_sim_steps"], 1),
        "bare_sim_control_steps_per_s": round(bare_ctrl, 1),
        "bare_sim_reset_1s_steps_per_s": round(rate["bare_sim_steps_reset_1s"], 1),
        "stable_pd_sim_steps_per_s": round(rate["stable_pd_sim_steps"], 1),
        "ratio_vs_pybullet_env": round(rate["motionfix"] / rate["pybullet_env"], 3),
        "ratio_vs_bare_sim": round(rate["motionfix"] / bare_ctrl, 3),
        "ratio_vs_bare_sim_reset_1s": round(rate["motionfix"] * 8 / rate["bare_sim_steps_reset_1s"], 3),
        "ratio_vs_stable_pd_floor": round(rate["motionfix"] * 8 / rate["stable_pd_sim_steps"], 3),
        "motionfix_physics_share": round(PHYSICS_SECONDS[0] / subjects["motionfix"].seconds, 3),
        "targets": {"ratio_vs_pybullet_env": 1.5, "ratio_vs_bare_sim": 0.8},
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                   f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}",
    }
    atomic_write(HERE / "rl_throughput.json", json.dumps(out, indent=2) + "\n")
    md = [
        "# RL environment throughput (control steps per second, one core)",
        "",
        f"Walk clip, 240 Hz simulation, 30 Hz policy; every subject ran {ROUNDS} chunks of {CHUNK} control steps, "
        "interleaved, in one process (`OMP_NUM_THREADS=1 python benchmarks/bench_rl_throughput.py`). Other engineers' "
        "jobs shared the 2 cores, so absolute rates vary from run to run; the ratios are side by side.",
        "",
        "| subject | sim steps/s | control steps/s | motionfix relative to it |",
        "|---|---:|---:|---:|",
        f"| motionfix `rl.ImitationEnv` (full step: PD, 8 sim steps, obs, reward, fall check) | "
        f"{rate['motionfix'] * 8:.0f} | {rate['motionfix']:.0f} | 1 |",
        f"| PyBullet `pybullet_envs.deep_mimic` env | {rate['pybullet_env'] * 8:.0f} | {rate['pybullet_env']:.0f} | "
        f"**{out['ratio_vs_pybullet_env']:.2f}x** (target >= 1.5x) |",
        f"| bare `stepSimulation`, uncontrolled humanoid (collapses, lies) | {rate['bare_sim_steps']:.0f} | "
        f"{bare_ctrl:.0f} | **{out['ratio_vs_bare_sim'] * 100:.0f} %** (target >= 80 %) |",
        f"| bare `stepSimulation`, reset to the reference pose every 1 s | {rate['bare_sim_steps_reset_1s']:.0f} | "
        f"{rate['bare_sim_steps_reset_1s'] / 8:.0f} | {out['ratio_vs_bare_sim_reset_1s'] * 100:.0f} % |",
        f"| physics floor: 8 x (stable-PD command + `stepSimulation`), no Python around | "
        f"{rate['stable_pd_sim_steps']:.0f} | {rate['stable_pd_sim_steps'] / 8:.0f} | "
        f"{out['ratio_vs_stable_pd_floor'] * 100:.0f} % |",
        "",
        "PyBullet clears a stable-PD command after every simulation step, so each of the 8 steps of a control step "
        "pays one `setJointMotorControlMultiDofArray(STABLE_PD_CONTROL)` call, which computes the mass matrix and "
        "costs about as much as the step itself; the last row is that floor. The Python around it (targets, four "
        "batched state queries, observation, reward, contacts) is the gap between the first and the last row "
        "(the floor runs upright for 1 s from frame 0, the env also pays for falls and resets). Measured inside the "
        f"motionfix env in the same run: {out['motionfix_physics_share'] * 100:.0f} % of its time is spent in the "
        f"stable-PD commands and `stepSimulation`, {100 - out['motionfix_physics_share'] * 100:.0f} % in Python "
        "and the state queries.",
        "",
        f"Machine: {out['machine']}.",
        "",
    ]
    atomic_write(HERE / "rl_throughput.md", "\n".join(md))
    print("\n".join(md))
    return out


if __name__ == "__main__":
    main()
