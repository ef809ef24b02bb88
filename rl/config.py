"""Typed configuration of the imitation stage: environment, PD gains, helper wrench and PPO.

Every config is a frozen dataclass whose fields declare their help and unit (:func:`motionfix.options.option`, from
which the command line's flags are generated); ``to_dict``/``from_dict`` round-trip it through JSON (the run folder
keeps ``config.json``). Gains are addressed by joint name, never by index.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from motionfix.options import option

__all__ = ["JointGains", "default_gains", "EnvConfig", "TrackConfig", "PPOConfig", "to_dict", "from_dict",
           "RunConfig"]


@dataclass(frozen=True)
class JointGains:
    """Stable-PD gains of one joint (applied to every rotational degree of freedom of the joint)."""

    kp: float = option(help="position gain", unit="N m/rad")
    kd: float = option(help="velocity gain", unit="N m s/rad")
    max_force: float = option(help="torque limit per degree of freedom", unit="N m")

def default_gains() -> dict[str, JointGains]:
    """DeepMimic's humanoid gains (``humanoid3d`` character file, as PyBullet's port uses them), by joint name."""
    table = {  # name: (kp, max torque)
        "chest": (1000.0, 200.0), "neck": (100.0, 50.0),
        "right_hip": (500.0, 200.0), "left_hip": (500.0, 200.0),
        "right_knee": (500.0, 150.0), "left_knee": (500.0, 150.0),
        "right_ankle": (400.0, 90.0), "left_ankle": (400.0, 90.0),
        "right_shoulder": (400.0, 100.0), "left_shoulder": (400.0, 100.0),
        "right_elbow": (300.0, 60.0), "left_elbow": (300.0, 60.0),
    }
    return {name: JointGains(kp, kp / 10.0, f) for name, (kp, f) in table.items()}


@dataclass(frozen=True)
class EnvConfig:
    """The imitation environment (each field's help and unit are declared with it, :mod:`motionfix.options`)."""

    sim_hz: float = option(240.0, "physics rate (PyBullet setTimeStep(1 / sim_hz))", unit="Hz")
    policy_hz: float = option(30.0, "control rate; sim_hz must be a multiple of it", unit="Hz")
    episode_seconds: float = option(10.0, "time limit of an episode (an episode also ends where a non-looping "
                                          "reference ends)", unit="s")
    random_start: bool = option(True, "reference state initialisation at a random phase (else every episode starts "
                                      "at frame 0)")
    residual_actions: bool = option(True, "actions are offsets on the reference pose (else absolute PD targets)")
    velocity_targets: bool = option(False, "the PD's target velocities are the reference's joint velocities at the "
                                           "next control step (feed-forward); else 0, DeepMimic's choice, whose "
                                           "damping kd = kp / 10 then pulls every joint toward rest and makes it lag "
                                           "the reference by about kd / kp = 0.1 s unless the policy leads it")
    action_scale: float = option(0.5, "rotation that an action of 1 means: rotation-vector length for spherical "
                                      "joints, angle for revolute joints", unit="rad")
    gains: Mapping[str, JointGains] = option(default_factory=dict, cli=False,
                                             help="joint name -> JointGains; joints not listed get default_gains()")
    self_collision: bool = option(True, "collide the humanoid's links with each other (non-adjacent pairs), as "
                                        "DeepMimic does")
    friction: float = option(0.9, "lateral friction coefficient of the ground and the links")
    solver_iterations: int = option(10, "PyBullet constraint solver iterations")
    ground_tolerance: float = option(0.05, "how far the reference's first frame may reach below the ground before "
                                           "it is rejected", unit="m")
    early_termination: bool = option(True, "end the episode (terminated) when a link other than the feet touches "
                                           "the ground")

    def __post_init__(self):
        for name in ("sim_hz", "policy_hz", "episode_seconds", "action_scale", "friction"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0):
                raise ValueError(f"EnvConfig.{name} must be positive, got {v!r}")
        ratio = self.sim_hz / self.policy_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"EnvConfig.sim_hz ({self.sim_hz}) must be a multiple of policy_hz ({self.policy_hz})")
        gains = {k: (v if isinstance(v, JointGains) else JointGains(**v)) for k, v in dict(self.gains).items()}
        object.__setattr__(self, "gains", gains)

    @property
    def substeps(self) -> int:
        """Simulation steps per control step."""
        return int(round(self.sim_hz / self.policy_hz))

    def joint_gains(self, name: str) -> JointGains:
        """Gains of joint ``name`` (the configured ones, else the default table)."""
        if name in self.gains:
            return self.gains[name]
        table = default_gains()
        if name not in table:
            raise KeyError(f"no PD gains for joint {name!r}; give them in EnvConfig.gains")
        return table[name]


@dataclass(frozen=True)
class TrackConfig:
    """``motionfix track``: PD tracking of the reference with a root helper wrench (no learning).

    The helper is a PD controller on the root toward the reference, applied at the base each simulation step:
    ``F = m (kp_pos (p_ref - p) + kd_pos (v_ref - v))`` and ``tau = m (kp_rot * rotvec(q_ref q^-1) + kd_rot (w_ref - w))``
    (gains per unit body mass, so the helper is as stiff for any body). The wrench acts on the pelvis, whose own mass
    and inertia are small, so its damping must stay low for the explicit (once per simulation step) wrench to be
    stable: ``kd_pos = 40`` already chatters on some clips.
    """

    env: EnvConfig = option(default_factory=lambda: EnvConfig(random_start=False, early_termination=False),
                            help="the simulation settings (rates, joint gains, collisions)")
    seconds: float | None = option(None, "how long to track (default: one pass through the clip, at least 2 s for "
                                         "loops)", unit="s")
    kp_pos: float = option(400.0, "helper position gain per kg of body mass", unit="1/s^2")
    kd_pos: float = option(20.0, "helper velocity gain per kg of body mass", unit="1/s")
    kp_rot: float = option(10.0, "helper orientation gain per kg of body mass", unit="N m/kg/rad")
    kd_rot: float = option(0.1, "helper angular velocity gain per kg of body mass", unit="N m s/kg/rad")
    track_velocity: bool = option(True, "give the joint PD the reference joint velocities as velocity targets (else "
                                        "0, as DeepMimic's policy PD does); tracking without a policy follows the "
                                        "clip much more closely with them")

    def __post_init__(self):
        if isinstance(self.env, Mapping):
            object.__setattr__(self, "env", EnvConfig(**dict(self.env)))
        if self.seconds is not None and not self.seconds > 0:
            raise ValueError(f"TrackConfig.seconds must be positive, got {self.seconds}")
        for name in ("kp_pos", "kd_pos", "kp_rot", "kd_rot"):
            if getattr(self, name) < 0:
                raise ValueError(f"TrackConfig.{name} must be >= 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class PPOConfig:
    """Proximal policy optimisation (Schulman et al. 2017), cleanrl's continuous-action recipe (each field's help is
    declared with it, :mod:`motionfix.options`).

    With ``desired_kl`` the step size is divided by 1.5 when an epoch's mean approximate KL is above twice the value
    and multiplied by 1.5 below half of it, within ``learning_rate`` x [1e-3, 10]: a small action noise makes the KL
    of a given change of the mean large (it grows with 1/std^2), which a fixed step size ignores.
    """

    total_steps: int = option(100_000, "environment (control) steps to collect, summed over the workers")
    num_envs: int = option(2, "parallel environments, split over the workers")
    workers: int = option(0, "rollout worker processes, each stepping its environments with a copy of the policy "
                             "(rl.rollout.CollectorPool): 0 = one per core (at most one per environment); 1 = none, "
                             "all in this process; n = n (at most one per environment)")
    rollout_steps: int = option(512, "steps per environment per update (batch = num_envs * rollout_steps)")
    epochs: int = option(10, "optimisation passes over each batch")
    minibatches: int = option(8, "minibatches per pass")
    learning_rate: float = option(3e-4, "Adam step size")
    anneal_lr: bool = option(True, "decay the step size linearly to 0 (ignored with desired_kl)")
    gamma: float = option(0.95, "discount factor (DeepMimic: 0.95)")
    gae_lambda: float = option(0.95, "GAE parameter (DeepMimic: 0.95)")
    clip_coef: float = option(0.2, "PPO probability-ratio clip")
    clip_vloss: bool = option(False, "clip the value loss as well")
    ent_coef: float = option(0.0, "entropy bonus weight")
    vf_coef: float = option(0.5, "value loss weight")
    max_grad_norm: float = option(0.5, "gradient norm clip")
    target_kl: float | None = option(None, "stop an update's epochs early above this approximate KL (none: never)")
    desired_kl: float | None = option(None, "adapt the step size to keep each epoch's mean approximate KL near this "
                                            "value (none: the fixed or annealed step size)")
    hidden: tuple[int, ...] = option((256, 256), "hidden layer sizes of the actor and critic MLPs")
    init_log_std: float = option(-1.0, "initial log standard deviation of the Gaussian policy")
    normalize_obs: bool = option(True, "running observation normalisation (its statistics are part of the "
                                       "checkpoint)")
    seed: int = option(0, "seeds torch, numpy and the environments")
    checkpoint_every: int = option(10, "updates between checkpoints")
    torch_threads: int = option(0, "intra-op threads of torch in the learner, 0 = one per core (the rollout workers, "
                                   "one thread each, wait while it learns; an OMP_NUM_THREADS set in the environment "
                                   "caps it)")

    def __post_init__(self):
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        for name in ("total_steps", "num_envs", "rollout_steps", "epochs", "minibatches", "checkpoint_every"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v > 0):
                raise ValueError(f"PPOConfig.{name} must be a positive integer, got {v!r}")
        if (self.num_envs * self.rollout_steps) % self.minibatches:
            raise ValueError(f"PPOConfig: batch {self.num_envs * self.rollout_steps} is not divisible by "
                             f"{self.minibatches} minibatches")
        for name in ("workers", "torch_threads"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 0):
                raise ValueError(f"PPOConfig.{name} must be an integer >= 0 (0: one per core), got {v!r}")
        for name in ("target_kl", "desired_kl"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and v > 0):
                raise ValueError(f"PPOConfig.{name} must be positive or None, got {v!r}")
        if not (0 < self.gamma <= 1 and 0 <= self.gae_lambda <= 1):
            raise ValueError(f"PPOConfig: gamma must be in (0, 1] and gae_lambda in [0, 1], got {self.gamma} and {self.gae_lambda}")

    @classmethod
    def imitation(cls, **overrides) -> "PPOConfig":
        """The learner with which the long learning benchmark learned the cleaned 10 s walk from frame 0
        (``benchmarks/rl_long.md``), and ``motionfix imitate``'s defaults.

        It differs from the class defaults (cleanrl's and DeepMimic's choices) in four fields: 2048 steps per
        environment per update, a longer horizon (gamma 0.99), a smaller initial action noise (std exp(-1.6) = 0.2)
        and the KL-adaptive step size (0.03); with a fixed step (and DeepMimic's zero PD target velocities) the long
        run's episodes stayed at about 1 s. Pair it with ``EnvConfig(velocity_targets=True)``. ``overrides`` replace
        any field, those four included.
        """
        recipe = {"rollout_steps": 2048, "gamma": 0.99, "init_log_std": -1.6, "desired_kl": 0.03}
        return cls(**{**recipe, **overrides})

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.rollout_steps

    @property
    def minibatch_size(self) -> int:
        return self.batch_size // self.minibatches

    @property
    def num_updates(self) -> int:
        return max(1, self.total_steps // self.batch_size)


@dataclass(frozen=True)
class RunConfig:
    """What a training run folder's ``config.json`` holds: the environment and the learner."""

    env: EnvConfig = option(default_factory=EnvConfig, help="the imitation environment")
    ppo: PPOConfig = option(default_factory=PPOConfig, help="the learner")

    def save(self, path: str | Path) -> Path:
        from motionfix.fileio import atomic_write

        return atomic_write(path, json.dumps(to_dict(self), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> "RunConfig":
        from motionfix.errors import FormatError
        from motionfix.fileio import check_input_file

        p = check_input_file(path)
        try:
            doc = json.loads(p.read_text(encoding="utf-8"))
            return cls(env=from_dict(EnvConfig, doc["env"]), ppo=from_dict(PPOConfig, doc["ppo"]))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
            raise FormatError(p, f"not a valid run config: {e}") from None


def to_dict(cfg: Any) -> dict:
    """A JSON-ready dict of a config dataclass (nested configs and gains included)."""
    out = {}
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            v = to_dict(v)
        elif isinstance(v, Mapping):
            v = {k: (dataclasses.asdict(x) if dataclasses.is_dataclass(x) else x) for k, x in v.items()}
        elif isinstance(v, tuple):
            v = list(v)
        out[f.name] = v
    return out


def from_dict(cls, d: Mapping[str, Any]):
    """Build config ``cls`` from a dict written by :func:`to_dict`; unknown keys raise ``ValueError``."""
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields {unknown}")
    return cls(**dict(d))
