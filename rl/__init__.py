"""rl: the compact DeepMimic imitation stage (PyBullet environment, PPO in PyTorch).

* :class:`ImitationEnv`: Gymnasium environment, the DeepMimic humanoid imitating a :class:`motionfix.Motion`
  (240 Hz stable PD, 30 Hz policy, reference state initialisation, early termination, the paper's reward).
* :func:`imitate` / :func:`evaluate`: train a policy with PPO into a run folder and evaluate it.
* :func:`track`: PD tracking with a root helper wrench, no learning; the help needed as a share of body weight.

Unlike :mod:`motionfix`, this package imports torch (lazily, in :mod:`rl.ppo`) and pybullet.
"""
from __future__ import annotations

from .config import EnvConfig, JointGains, PPOConfig, RunConfig, TrackConfig, default_gains
from .env import ImitationEnv, action_layout, observation_size
from .imitate import EvalResult, evaluate, imitate, load_policy
from .reference import Reference, build_reference
from .reward import PoseState, RewardTerms, imitation_reward
from .track import TrackResult, track

__all__ = [
    "ImitationEnv", "EnvConfig", "PPOConfig", "RunConfig", "TrackConfig", "JointGains", "default_gains",
    "imitate", "evaluate", "EvalResult", "load_policy", "track", "TrackResult", "Reference", "build_reference",
    "PoseState", "RewardTerms", "imitation_reward", "observation_size", "action_layout",
]
