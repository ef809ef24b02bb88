"""Typed configuration of the imitation stage: environment, PD gains, helper wrench and PPO.

Every config is a frozen dataclass whose fields are documented with units; ``to_dict``/``from_dict`` round-trip it
through JSON (the run folder keeps ``config.json``). Gains are addressed by joint name, never by index.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

__all__ = ["JointGains", "default_gains", "EnvConfig", "TrackConfig", "PPOConfig", "to_dict", "from_dict",
           "RunConfig"]


@dataclass(frozen=True)
class JointGains:
    """Stable-PD gains of one joint (applied to every rotational degree of freedom of the joint).

    Attributes:
        kp: position gain, N m / rad.
        kd: velocity gain, N m s / rad.
        max_force: torque limit per degree of freedom, N m.
    """

    kp: float
    kd: float
    max_force: float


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
    """The imitation environment.

    Attributes:
        sim_hz: physics rate, Hz (PyBullet ``setTimeStep(1 / sim_hz)``).
        policy_hz: control rate, Hz; ``sim_hz`` must be a multiple of it.
        episode_seconds: time limit of an episode, s (an episode also ends where a non-looping reference ends).
        random_start: reference state initialisation at a random phase (else every episode starts at frame 0).
        residual_actions: actions are offsets on the reference pose (else absolute PD targets).
        velocity_targets: the PD's target velocities are the reference's joint velocities at the next control step
            (feed-forward); else 0, DeepMimic's choice, whose damping ``kd = kp / 10`` then pulls every joint toward
            rest and makes it lag the reference by about ``kd / kp = 0.1 s`` unless the policy leads it.
        action_scale: rotation (rad) that an action of 1 means: rotation-vector length for spherical joints, angle
            for revolute joints.
        gains: joint name -> :class:`JointGains`; joints not listed get :func:`default_gains`.
        self_collision: collide the humanoid's links with each other (non-adjacent pairs), as DeepMimic does.
        friction: lateral friction coefficient of the ground and the links.
        solver_iterations: PyBullet constraint solver iterations.
        ground_tolerance: how far (m) the reference's first frame may reach below the ground before it is rejected.
        early_termination: end the episode (``terminated``) when a link other than the feet touches the ground.
    """

    sim_hz: float = 240.0
    policy_hz: float = 30.0
    episode_seconds: float = 10.0
    random_start: bool = True
    residual_actions: bool = True
    velocity_targets: bool = False
    action_scale: float = 0.5
    gains: Mapping[str, JointGains] = field(default_factory=dict)
    self_collision: bool = True
    friction: float = 0.9
    solver_iterations: int = 10
    ground_tolerance: float = 0.05
    early_termination: bool = True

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
    (gains per unit body mass, so the helper is as stiff for any body).

    Attributes:
        env: the simulation settings (rates, joint gains, collisions).
        seconds: how long to track, s (default: one pass through the clip, at least 2 s for loops).
        kp_pos: 1/s^2; kd_pos: 1/s; kp_rot: N m / kg / rad; kd_rot: N m s / kg / rad. The wrench acts on the
            pelvis, whose own mass and inertia are small, so its damping must stay low for the explicit (once per
            simulation step) wrench to be stable: ``kd_pos = 40`` already chatters on some clips.
        track_velocity: give the joint PD the reference joint velocities as velocity targets (else 0, as DeepMimic's
            policy PD does); tracking without a policy follows the clip much more closely with them.
    """

    env: EnvConfig = field(default_factory=lambda: EnvConfig(random_start=False, early_termination=False))
    seconds: float | None = None
    kp_pos: float = 400.0
    kd_pos: float = 20.0
    kp_rot: float = 10.0
    kd_rot: float = 0.1
    track_velocity: bool = True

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
    """Proximal policy optimisation (Schulman et al. 2017), cleanrl's continuous-action recipe.

    Attributes:
        total_steps: environment (control) steps to collect, summed over the workers.
        num_envs: parallel environments, split over the ``workers``.
        workers: rollout worker processes, each stepping its environments with a copy of the policy
            (:class:`rl.rollout.CollectorPool`): 0 = one per core (at most one per environment); 1 = none, all in
            this process; n = n (at most one per environment).
        rollout_steps: steps per environment per update (batch = ``num_envs * rollout_steps``).
        epochs: optimisation passes over each batch; minibatches: minibatches per pass.
        learning_rate: Adam step size; anneal_lr: decay it linearly to 0 (ignored with ``desired_kl``).
        desired_kl: adapt the step size to keep each epoch's mean approximate KL near this value (divide it by 1.5
            above twice the value, multiply by 1.5 below half of it, within ``learning_rate`` x [1e-3, 10]); ``None``:
            the fixed or annealed step size. A small action noise makes the KL of a given change of the mean large
            (it grows with 1/std^2), which a fixed step size ignores.
        gamma, gae_lambda: discount and GAE parameter (DeepMimic: 0.95 and 0.95).
        clip_coef: PPO ratio clip; clip_vloss: clip the value loss as well.
        ent_coef, vf_coef: entropy bonus and value loss weights; max_grad_norm: gradient clip.
        target_kl: stop an update's epochs early above this approximate KL (None: never).
        hidden: hidden layer sizes of the actor and critic MLPs.
        init_log_std: initial log standard deviation of the Gaussian policy.
        normalize_obs: running observation normalisation (its statistics are part of the checkpoint).
        seed: seeds torch, numpy and the environments.
        checkpoint_every: updates between checkpoints.
        torch_threads: intra-op threads of torch in the learner, 0 = one per core (the rollout workers, one thread
            each, wait while it learns; an ``OMP_NUM_THREADS`` set in the environment caps it).
    """

    total_steps: int = 100_000
    num_envs: int = 2
    workers: int = 0
    rollout_steps: int = 512
    epochs: int = 10
    minibatches: int = 8
    learning_rate: float = 3e-4
    anneal_lr: bool = True
    gamma: float = 0.95
    gae_lambda: float = 0.95
    clip_coef: float = 0.2
    clip_vloss: bool = False
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: float | None = None
    desired_kl: float | None = None
    hidden: tuple[int, ...] = (256, 256)
    init_log_std: float = -1.0
    normalize_obs: bool = True
    seed: int = 0
    checkpoint_every: int = 10
    torch_threads: int = 0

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

    env: EnvConfig = field(default_factory=EnvConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)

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
