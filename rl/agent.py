"""The policy network: :class:`Agent` (Gaussian actor and value critic) and :class:`RunningMeanStd`, the observation
normaliser it carries in its state dict. Used by :mod:`rl.ppo` (the learner) and :mod:`rl.rollout` (the collectors
step environments beside a copy of it), neither of which imports the other for it.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch
from torch import nn
from torch.distributions import Normal

__all__ = ["Agent", "RunningMeanStd"]


# ---- the network ---------------------------------------------------------------------------------------------------
class RunningMeanStd(nn.Module):
    """Running mean and variance of observations (parallel-algorithm update), kept as buffers so that they are saved
    in the state dict. ``shape``: the observation shape."""

    def __init__(self, shape: tuple[int, ...], epsilon: float = 1e-4):
        super().__init__()
        self.register_buffer("mean", torch.zeros(shape, dtype=torch.float64))
        self.register_buffer("var", torch.ones(shape, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(epsilon, dtype=torch.float64))

    def update(self, x: torch.Tensor) -> None:
        """Fold a batch (B, *shape) into the statistics."""
        x = x.reshape(-1, *self.mean.shape).to(torch.float64)
        b_mean, b_var, b_count = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        delta = b_mean - self.mean
        total = self.count + b_count
        m2 = self.var * self.count + b_var * b_count + delta ** 2 * self.count * b_count / total
        self.mean += delta * b_count / total
        self.var.copy_(m2 / total)
        self.count.fill_(float(total))

    def normalize(self, x: torch.Tensor, clip: float = 10.0) -> torch.Tensor:
        return torch.clamp((x - self.mean.float()) / torch.sqrt(self.var.float() + 1e-8), -clip, clip)


def _mlp(sizes: Sequence[int], out_std: float) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        lin = nn.Linear(a, b)
        last = i == len(sizes) - 2
        nn.init.orthogonal_(lin.weight, out_std if last else math.sqrt(2))
        nn.init.zeros_(lin.bias)
        layers.append(lin)
        if not last:
            layers.append(nn.Tanh())
    return nn.Sequential(*layers)


class Agent(nn.Module):
    """Gaussian actor and value critic, two separate MLPs with tanh activations.

    Args:
        obs_dim, act_dim: observation and action sizes.
        hidden: hidden layer sizes; init_log_std: initial log standard deviation of the actions.
        normalize_obs: normalise observations with :class:`RunningMeanStd` (updated by :func:`train`).
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (256, 256), init_log_std: float = -1.0,
                 normalize_obs: bool = True):
        super().__init__()
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.normalize_obs = normalize_obs
        self.obs_rms = RunningMeanStd((obs_dim,))
        self.critic = _mlp([obs_dim, *hidden, 1], 1.0)
        self.actor_mean = _mlp([obs_dim, *hidden, act_dim], 0.01)
        self.actor_logstd = nn.Parameter(torch.full((act_dim,), float(init_log_std)))

    def prepare(self, obs) -> torch.Tensor:
        """Raw observations (B, obs_dim) -> the network's (normalised) input."""
        x = torch.as_tensor(np.asarray(obs), dtype=torch.float32)
        return self.obs_rms.normalize(x) if self.normalize_obs else x

    def value(self, x: torch.Tensor) -> torch.Tensor:
        """(B,) state values of prepared inputs."""
        return self.critic(x).squeeze(-1)

    def distribution(self, x: torch.Tensor) -> Normal:
        mean = self.actor_mean(x)
        return Normal(mean, self.actor_logstd.expand_as(mean).exp())

    def act(self, x: torch.Tensor, action: torch.Tensor | None = None, deterministic: bool = False,
            generator: torch.Generator | None = None):
        """Sample (or score) actions: returns ``(action (B, A), log_prob (B,), entropy (B,), value (B,))``; samples
        are drawn with ``generator`` (default: torch's global one)."""
        dist = self.distribution(x)
        if action is None:
            action = dist.mean if deterministic else (
                dist.mean + dist.stddev * torch.randn(dist.mean.shape, generator=generator))
        return action, dist.log_prob(action).sum(-1), dist.entropy().sum(-1), self.value(x)
