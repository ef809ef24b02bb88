"""Imitation runs: train a policy on a reference motion (``motionfix imitate``) and evaluate it (``motionfix play``).

A run folder holds ``reference.txt`` (the motion, DeepMimic format), ``config.json`` (:class:`~rl.config.RunConfig`),
``checkpoint.pt``, ``log.csv``/``log.json`` and ``learning_curve.png`` (see :mod:`rl.ppo`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from motionfix import Motion, Skeleton
from motionfix.fileio import atomic_write

from .config import EnvConfig, PPOConfig, RunConfig
from .reward import TERMS

__all__ = ["EnvFactory", "imitate", "evaluate", "EvalResult", "completed_share", "load_policy", "policy_identity"]


@dataclass(frozen=True)
class EnvFactory:
    """A picklable recipe for an :class:`~rl.env.ImitationEnv` (for subprocess workers): the reference file and
    the config (a :class:`~motionfix.Motion` holds read-only mappings that do not pickle, a path does)."""

    reference: str
    config: EnvConfig

    def __call__(self):
        import motionfix as mf

        from .env import ImitationEnv

        return ImitationEnv(mf.load(self.reference), self.config)


def policy_identity(skeleton: Skeleton, config: EnvConfig) -> dict:
    """What a checkpoint must match to drive an environment: skeleton, joints and the action convention."""
    extra = {"velocity_targets": True} if config.velocity_targets else {}  # (absent: checkpoints from before)
    return {**extra, "skeleton": skeleton.name, "joints": list(skeleton.names),
            "residual_actions": config.residual_actions,
            "policy_hz": config.policy_hz}


def imitate(motion: Motion, out_dir: str | Path, env_config: EnvConfig = EnvConfig(velocity_targets=True),
            ppo_config: PPOConfig = PPOConfig.imitation(), *, resume: bool = False,
            callback: Callable[[dict], None] | None = None):
    """Train a policy that imitates ``motion`` with PPO; returns :class:`rl.ppo.TrainResult`.

    The default configs are ``motionfix imitate``'s: the reference's joint velocities as PD target velocities and
    :meth:`PPOConfig.imitation` (``total_steps`` 100000; the long benchmark's 10 s walk took millions).

    The motion is checked first (``ValueError`` if shorter than one policy step or below the ground), written to
    ``out_dir/reference.txt`` and the config to ``out_dir/config.json``. ``resume`` continues the run in ``out_dir``.
    """
    from data_formats import deepmimic

    from .env import ImitationEnv
    from .ppo import train
    from .reference import check_reference_motion

    check_reference_motion(motion, env_config.policy_hz, env_config.ground_tolerance)
    if motion.skeleton != Skeleton.humanoid():
        raise ValueError(f"imitation simulates the DeepMimic humanoid; the motion is on {motion.skeleton.name!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ref_path = out / "reference.txt"
    if resume:
        saved = RunConfig.load(out / "config.json")
        env_config = saved.env
    else:
        atomic_write(ref_path, deepmimic.dumps(motion))
    RunConfig(env_config, ppo_config).save(out / "config.json")
    factory = EnvFactory(str(ref_path), env_config)
    probe = ImitationEnv(motion, env_config)  # fail here, in this process, on a bad reference
    probe.close()
    identity = {**policy_identity(motion.skeleton, env_config),
                "title": f"imitating {Path(str(motion.metadata.get('source', 'motion'))).name}"}
    return train([factory] * ppo_config.num_envs, ppo_config, out, identity=identity, resume=resume,
                 dt=1.0 / env_config.policy_hz, callback=callback)


def load_policy(run_dir: str | Path):
    """``(agent, run_config, reference_motion)`` of a run folder; the checkpoint is checked against the skeleton."""
    import motionfix as mf

    from .env import observation_size
    from .ppo import Agent, load_checkpoint

    run = Path(run_dir)
    if not run.is_dir():
        raise FileNotFoundError(f"{run}: no such run folder")
    cfg = RunConfig.load(run / "config.json")
    motion = mf.load(run / "reference.txt")
    sk = motion.skeleton
    n_act = sum(3 if j.kind == "spherical" else 1 for j in sk.movable)
    identity = {**policy_identity(sk, cfg.env), "obs_dim": observation_size(sk), "act_dim": n_act}
    doc = load_checkpoint(run / "checkpoint.pt", identity)
    agent = Agent(identity["obs_dim"], n_act, cfg.ppo.hidden, cfg.ppo.init_log_std, cfg.ppo.normalize_obs)
    agent.load_state_dict(doc["model"])
    agent.eval()
    return agent, cfg, motion


@dataclass(frozen=True)
class EvalResult:
    """Evaluation of a policy: per episode lengths (s), returns, falls; mean reward terms over all steps.

    ``completed``: per episode, the share of what the episode could run (from its start to the end of a non-looping
    clip, else to the time limit) that it ran without a fall, in [0, 1]; 1.0 only for an episode that reached the
    end. ``clip_seconds``: what an episode from frame 0 could run, s (the clip's length, or the time limit if
    shorter, or for a looping clip)."""

    episode_seconds: tuple[float, ...]
    returns: tuple[float, ...]
    falls: int
    terms: dict = field(default_factory=dict)
    video: Path | None = None
    completed: tuple[float, ...] = ()
    clip_seconds: float | None = None

    @property
    def mean_episode_seconds(self) -> float:
        return float(np.mean(self.episode_seconds))

    @property
    def mean_completed(self) -> float:
        """Mean share of the possible episode run without a fall (NaN without ``completed``)."""
        return float(np.mean(self.completed)) if self.completed else float("nan")

    @property
    def all_completed(self) -> bool:
        """Every episode ran to its end without a fall."""
        return bool(self.completed) and self.falls == 0 and min(self.completed) >= 1.0

    def as_dict(self) -> dict:
        return {"episodes": len(self.returns), "mean_episode_seconds": self.mean_episode_seconds,
                "mean_return": float(np.mean(self.returns)), "falls": self.falls,
                "episode_seconds": list(self.episode_seconds), "mean_completed": self.mean_completed,
                "completed": list(self.completed), "all_completed": self.all_completed,
                "clip_seconds": self.clip_seconds, **self.terms,
                "video": None if self.video is None else str(self.video)}


def completed_share(start: int, end: int, fell: bool, reference_steps: int, max_steps: int, loop: bool) -> float:
    """Share of an episode's possible run that it ran without a fall: it started at reference sample ``start`` and
    ended at sample ``end`` (a fall there if ``fell``: that step does not count). It could run to the clip's last
    sample ``reference_steps - 1`` (non-looping) or for ``max_steps`` steps (the time limit), whichever is first."""
    possible = max_steps if loop else min(max_steps, reference_steps - 1 - start)
    ran = end - start - int(bool(fell))
    return float(min(1.0, max(0.0, ran / max(1, possible))))


def evaluate(run_dir: str | Path, episodes: int = 5, *, deterministic: bool = True, seed: int = 0,
             random_start: bool = False, video: str | Path | None = None,
             beside_reference: bool = False) -> EvalResult:
    """Run a trained policy for ``episodes`` episodes (from frame 0 unless ``random_start``); optional video
    (``.mp4`` mp4v, ``.avi`` MJPG or ``.webm`` VP8 through OpenCV) of the first episode: PyBullet's camera image, or
    with ``beside_reference`` the reference's and the simulated character's skeletons side by side
    (:func:`motionfix.video.write_video`; a ``.webm`` plays in the quality report)."""
    import dataclasses

    import torch

    from .env import ImitationEnv

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    agent, cfg, motion = load_policy(run_dir)
    env_cfg = dataclasses.replace(cfg.env, random_start=random_start)
    camera_video = video is not None and not beside_reference
    env = ImitationEnv(motion, env_cfg, render_mode="rgb_array" if camera_video else None)
    writer, tmp_video = _video_writer(video, env_cfg.policy_hz) if camera_video else (None, None)
    if video is not None and beside_reference:
        from motionfix.fileio import check_output_path

        check_output_path(video, [Path(run_dir) / "reference.txt"])
    record = [] if video is not None and beside_reference else None  # the first episode: (state, sample)
    lengths, returns, falls, completed = [], [], 0, []
    sums = {t: 0.0 for t in TERMS}
    n_steps = 0
    ref = env.reference
    torch.manual_seed(seed)
    try:
        for ep in range(episodes):
            obs, reset_info = env.reset(seed=seed + ep)
            ret = 0.0
            if record is not None and ep == 0:
                record.append((env.sim.read(), reset_info["start_step"]))
            while True:
                with torch.no_grad():
                    action, *_ = agent.act(agent.prepare(obs[None]), deterministic=deterministic)
                obs, r, terminated, truncated, info = env.step(action[0].numpy())
                ret += r
                n_steps += 1
                for t in TERMS:
                    sums[t] += info[f"reward_{t}"]
                if writer is not None and ep == 0:
                    writer.write(np.ascontiguousarray(env.render()[..., ::-1]))
                if record is not None and ep == 0:
                    record.append((env.sim.read(), info["reference_step"]))
                if terminated or truncated:
                    lengths.append(info["time"])
                    returns.append(ret)
                    falls += int(info["fell"])  # (a clip's end is terminated too, and no fall)
                    completed.append(completed_share(reset_info["start_step"], info["reference_step"],
                                                     info["fell"], ref.n_steps, env.max_steps, ref.loop))
                    break
    except BaseException:
        if tmp_video is not None:
            writer.release()
            tmp_video.unlink(missing_ok=True)
        raise
    finally:
        env.close()
    if writer is not None:  # written beside the target, renamed into place when complete (atomic)
        writer.release()
        tmp_video.replace(video)
    if record is not None:
        _write_beside_video(env.reference, record, video)
    terms = {f"reward_{t}": sums[t] / n_steps for t in TERMS}
    clip_steps = env.max_steps if ref.loop else min(env.max_steps, ref.n_steps - 1)
    return EvalResult(tuple(lengths), tuple(returns), falls, terms, None if video is None else Path(video),
                      tuple(completed), clip_steps / env_cfg.policy_hz)


def _write_beside_video(reference, record: list, path: str | Path) -> None:
    """The reference's samples and the simulated character's states of ``record`` (``[(SimState, sample), ...]``)
    as two motions, drawn side by side (reference left, policy right) into ``path``."""
    from motionfix import Motion
    from motionfix.video import VideoConfig, write_video

    sk = reference.skeleton
    ks = np.array([k for _, k in record])
    states = [s for s, _ in record]
    fps = 1.0 / reference.dt
    sph = np.stack([s.pose.spherical for s in states])  # (T, S, 4)
    rev = np.stack([s.pose.revolute for s in states])  # (T, R)
    joints = {**{n: sph[:, i] / np.linalg.norm(sph[:, i], axis=-1, keepdims=True) for i, n in enumerate(sk.spherical)},
              **{n: rev[:, i] for i, n in enumerate(sk.revolute)}}
    root_q = np.stack([s.pose.root_rotation for s in states])
    policy = Motion(sk, fps, np.stack([s.root_position for s in states]),
                    root_q / np.linalg.norm(root_q, axis=-1, keepdims=True), joints)
    ref = Motion(sk, fps, reference.root_position[ks], reference.root_rotation[ks],
                 {n: reference.joint_rotations[n][ks] for n in sk.names if n in reference.joint_rotations})
    write_video(ref, policy, path, labels=("reference", "policy"), show_progress=False,
                config=VideoConfig(panel_size=(360, 360)))


def _video_writer(path: str | Path, fps: float):
    import cv2

    p = Path(path)
    codecs = {".mp4": "mp4v", ".avi": "MJPG", ".webm": "VP80"}
    if p.suffix.lower() not in codecs:
        raise ValueError(f"{p}: video must end in one of {', '.join(codecs)}")
    if not p.parent.exists():
        raise FileNotFoundError(f"{p.parent}: output directory does not exist")
    tmp = p.with_name(f".{p.stem}.partial{p.suffix}")
    w = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*codecs[p.suffix.lower()]), fps, (320, 240))
    if not w.isOpened():
        raise ValueError(f"{p}: OpenCV cannot write {codecs[p.suffix.lower()]} video")
    return w, tmp
