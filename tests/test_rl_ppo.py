"""PPO: GAE and the loss against plain-loop references, observation statistics, learning on an easy task,
checkpoints (atomic, safe loading, resume, corrupt and foreign files), determinism."""
from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from motionfix.errors import FormatError
from rl.config import PPOConfig, RunConfig, to_dict
from rl.agent import Agent, RunningMeanStd
from rl.ppo import adapt_learning_rate, compute_gae, load_checkpoint, ppo_loss, save_checkpoint, train


# ---- an easy task: match the action to a linear function of the observation --------------------------------------
class MatchEnv(gym.Env):
    """Observation uniform in [-1, 1]^3; reward 1 - ||a - W o||^2 / 2; episodes of 8 steps (truncated)."""

    W = np.array([[0.8, -0.5, 0.0], [0.0, 0.4, 0.7]])

    def __init__(self):
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._obs = None
        self._t = 0

    def _draw(self):
        self._obs = self.np_random.uniform(-1, 1, 3).astype(np.float32)
        return self._obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return self._draw(), {}

    def step(self, action):
        err = np.asarray(action) - self.W @ self._obs
        self._t += 1
        return self._draw(), float(1.0 - 0.5 * err @ err), False, self._t >= 8, {}


def _mean_return(agent: Agent, episodes: int = 40, seed: int = 123) -> float:
    env = MatchEnv()
    total = 0.0
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        done = False
        while not done:
            with torch.no_grad():
                a, *_ = agent.act(agent.prepare(obs[None]), deterministic=True)
            obs, r, te, tr, _ = env.step(np.clip(a[0].numpy(), -1, 1))
            total += r
            done = te or tr
    return total / episodes


SMALL = dict(num_envs=2, workers=1, rollout_steps=128, epochs=4, minibatches=4, hidden=(32, 32), learning_rate=3e-3,
             init_log_std=-0.5, checkpoint_every=1)


# ---- GAE and loss against plain loops ------------------------------------------------------------------------------
def _gae_plain(rewards, values, dones, last_values, gamma, lam):
    """Advantage as the explicit sum A_t = sum_l (gamma lam)^l delta_{t+l}, stopping at the episode's end."""
    T, N = len(rewards), len(rewards[0])
    adv = [[0.0] * N for _ in range(T)]
    for n in range(N):
        for t in range(T):
            total, factor = 0.0, 1.0
            for u in range(t, T):
                next_v = last_values[n] if u == T - 1 else values[u + 1][n]
                delta = rewards[u][n] + gamma * next_v * (1 - dones[u][n]) - values[u][n]
                total += factor * delta
                if dones[u][n]:
                    break
                factor *= gamma * lam
            adv[n and t or t][n] = total
    return adv


def test_gae_matches_a_plain_loop():
    g = torch.Generator().manual_seed(0)
    T, N = 9, 3
    rewards, values = torch.rand(T, N, generator=g), torch.rand(T, N, generator=g)
    dones = (torch.rand(T, N, generator=g) < 0.25).float()
    last = torch.rand(N, generator=g)
    adv, ret = compute_gae(rewards, values, dones, last, 0.95, 0.9)
    ref = _gae_plain(rewards.tolist(), values.tolist(), dones.tolist(), last.tolist(), 0.95, 0.9)
    assert torch.allclose(adv, torch.tensor(ref), atol=1e-6)
    assert torch.allclose(ret, adv + values)


def test_gae_with_lambda_one_is_the_discounted_return_minus_value():
    rewards = torch.tensor([[1.0], [2.0], [3.0]])
    values = torch.tensor([[0.5], [0.25], [0.125]])
    dones = torch.zeros(3, 1)
    adv, ret = compute_gae(rewards, values, dones, torch.tensor([4.0]), 0.9, 1.0)
    expected0 = 1 + 0.9 * 2 + 0.81 * 3 + 0.729 * 4
    assert ret[0, 0].item() == pytest.approx(expected0)
    assert adv[2, 0].item() == pytest.approx(3 + 0.9 * 4 - 0.125)


def test_ppo_loss_matches_a_plain_loop():
    g = torch.Generator().manual_seed(1)
    B = 16
    new_lp, old_lp = torch.randn(B, generator=g) * 0.3, torch.randn(B, generator=g) * 0.3
    adv, ret = torch.randn(B, generator=g), torch.randn(B, generator=g)
    new_v, old_v = torch.randn(B, generator=g), torch.randn(B, generator=g)
    ent = torch.rand(B, generator=g)
    c, vf, ec = 0.2, 0.5, 0.01
    for clip_v in (False, True):
        loss, stats = ppo_loss(new_lp, old_lp, adv, new_v, old_v, ret, ent, c, vf, ec, clip_v)
        a = adv.tolist()
        mean = sum(a) / B
        std = math.sqrt(sum((x - mean) ** 2 for x in a) / (B - 1))
        pg, vl = 0.0, 0.0
        for i in range(B):
            an = (a[i] - mean) / (std + 1e-8)
            ratio = math.exp(new_lp[i].item() - old_lp[i].item())
            pg += -min(ratio * an, min(max(ratio, 1 - c), 1 + c) * an) / B
            e_plain = (new_v[i].item() - ret[i].item()) ** 2
            if clip_v:
                vc = old_v[i].item() + min(max(new_v[i].item() - old_v[i].item(), -c), c)
                e_plain = max(e_plain, (vc - ret[i].item()) ** 2)
            vl += 0.5 * e_plain / B
        expected = pg - ec * ent.mean().item() + vf * vl
        assert loss.item() == pytest.approx(expected, rel=1e-5)
        assert stats["pg_loss"] == pytest.approx(pg, rel=1e-5) and stats["v_loss"] == pytest.approx(vl, rel=1e-5)


def test_running_mean_std_matches_numpy():
    rng = np.random.default_rng(0)
    rms = RunningMeanStd((4,), epsilon=0.0)
    batches = [rng.normal(3.0, 2.0, (n, 4)) for n in (5, 17, 1, 40)]
    for b in batches:
        rms.update(torch.as_tensor(b))
    all_ = np.concatenate(batches)
    assert np.allclose(rms.mean.numpy(), all_.mean(0)) and np.allclose(rms.var.numpy(), all_.var(0))


def test_the_network_is_re_exported_from_rl_ppo():
    import rl.ppo

    assert rl.ppo.Agent is Agent and rl.ppo.RunningMeanStd is RunningMeanStd


def test_ppo_config_is_checked():
    with pytest.raises(ValueError, match="not divisible"):
        PPOConfig(num_envs=3, rollout_steps=10, minibatches=4)
    with pytest.raises(ValueError, match="rollout_steps"):
        PPOConfig(rollout_steps=0)
    with pytest.raises(ValueError, match="desired_kl"):
        PPOConfig(desired_kl=0.0)


def test_imitation_recipe_differs_from_the_defaults_in_its_four_fields_and_takes_overrides():
    plain, recipe = to_dict(PPOConfig()), to_dict(PPOConfig.imitation())
    changed = {k: recipe[k] for k in plain if plain[k] != recipe[k]}
    assert changed == {"rollout_steps": 2048, "gamma": 0.99, "init_log_std": -1.6, "desired_kl": 0.03}
    tuned = PPOConfig.imitation(num_envs=4, desired_kl=None, gamma=0.9)
    assert (tuned.num_envs, tuned.desired_kl, tuned.gamma, tuned.rollout_steps) == (4, None, 0.9, 2048)
    with pytest.raises(ValueError, match="not divisible"):  # still checked
        PPOConfig.imitation(num_envs=3, minibatches=5)


def test_adaptive_learning_rate_steps_and_bounds():
    assert adapt_learning_rate(1e-3, 0.05, 0.01, 1e-3) == pytest.approx(1e-3 / 1.5)  # KL too large: smaller
    assert adapt_learning_rate(1e-3, 0.001, 0.01, 1e-3) == pytest.approx(1.5e-3)  # too small: larger
    assert adapt_learning_rate(1e-3, 0.01, 0.01, 1e-3) == 1e-3  # within [desired / 2, 2 desired]: kept
    assert adapt_learning_rate(1e-6, 1.0, 0.01, 1e-3) == pytest.approx(1e-6)  # floor: base x 1e-3
    assert adapt_learning_rate(1e-2, 0.0, 0.01, 1e-3) == pytest.approx(1e-2)  # ceiling: base x 10


def test_adaptive_learning_rate_holds_the_kl_near_its_target(tmp_path):
    """With a step size far too large for the task, the KL-adaptive rule brings each update's KL down toward the
    target and lowers the step size; the fixed step size leaves the KL far above it."""
    big = {**SMALL, "learning_rate": 3e-2, "anneal_lr": False}
    fixed = train([MatchEnv] * 2, PPOConfig(total_steps=2048, **big), tmp_path / "fixed").rows
    adapt = train([MatchEnv] * 2, PPOConfig(total_steps=2048, desired_kl=0.01, **big), tmp_path / "adapt").rows
    assert adapt[-1]["learning_rate"] < 3e-2 / 10
    assert np.mean([r["approx_kl"] for r in adapt[-3:]]) < 0.3 * np.mean([r["approx_kl"] for r in fixed[-3:]])


# ---- training ------------------------------------------------------------------------------------------------------
def test_short_run_improves_return_on_an_easy_task(tmp_path):
    cfg = PPOConfig(total_steps=3072, **SMALL)
    torch.manual_seed(cfg.seed)
    before = _mean_return(Agent(3, 2, cfg.hidden, cfg.init_log_std))
    res = train([MatchEnv] * 2, cfg, tmp_path / "run")
    doc = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    agent = Agent(3, 2, cfg.hidden, cfg.init_log_std)
    agent.load_state_dict(doc["model"])
    after = _mean_return(agent)
    assert res.global_step == 3072 and len(res.rows) == 12
    # the best possible return is 8; the untrained policy gets about 5.8 here
    assert after > before + 1.0 and after > 7.5
    assert res.rows[-1]["mean_return"] > res.rows[0]["mean_return"]
    for name in ("log.csv", "log.json", "learning_curve.png", "checkpoint.pt"):
        assert (tmp_path / "run" / name).stat().st_size > 0


@pytest.mark.parametrize("workers", [1, 2])
def test_training_is_deterministic_under_a_seed(tmp_path, workers):
    cfg = PPOConfig(total_steps=512, **{**SMALL, "workers": workers})
    a = train([MatchEnv] * 2, cfg, tmp_path / "a").rows
    b = train([MatchEnv] * 2, cfg, tmp_path / "b").rows
    drop = {"seconds", "steps_per_s"}

    def comparable(rows):
        return [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items() if k not in drop}
                for r in rows]
    assert comparable(a) == comparable(b)
    wa = load_checkpoint(tmp_path / "a" / "checkpoint.pt")["model"]
    wb = load_checkpoint(tmp_path / "b" / "checkpoint.pt")["model"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


def test_resume_continues_from_the_checkpoint(tmp_path):
    run = tmp_path / "run"
    first = train([MatchEnv] * 2, PPOConfig(total_steps=512, **SMALL), run)
    assert first.global_step == 512
    second = train([MatchEnv] * 2, PPOConfig(total_steps=1024, **SMALL), run, resume=True)
    assert second.global_step == 1024 and [r["update"] for r in second.rows] == [1, 2, 3, 4]
    assert load_checkpoint(run / "checkpoint.pt")["global_step"] == 1024
    # a title is descriptive: a run resumed under another one (its folder's reference.txt) is not refused ...
    third = train([MatchEnv] * 2, PPOConfig(total_steps=1536, **SMALL), run, resume=True,
                  identity={"title": "imitating reference.txt"})
    assert third.global_step == 1536
    # ... while what the policy controls is checked
    with pytest.raises(FormatError, match="skeleton"):
        train([MatchEnv] * 2, PPOConfig(total_steps=2048, **SMALL), run, resume=True, identity={"skeleton": "other"})


def test_subprocess_workers_run(tmp_path):
    cfg = PPOConfig(total_steps=256, **{**SMALL, "workers": 0})
    assert train([MatchEnv] * 2, cfg, tmp_path / "run").global_step == 256


class BrokenEnv(MatchEnv):
    """MatchEnv whose third step raises."""

    def step(self, action):
        if self._t == 2:
            raise RuntimeError("the simulator broke")
        return super().step(action)


def test_a_worker_collects_what_the_same_collector_collects_in_process():
    """Oracle: each worker process of a CollectorPool returns exactly the rollout that a Collector over its share of
    the environments, seeded alike, collects in this process (policy sent once per update, actions drawn from the
    per-collector generator), and the pool concatenates them in environment order."""
    from rl.rollout import Collector, CollectorPool, rollout_seed

    torch.manual_seed(0)
    agent = Agent(3, 2, (16,), -0.5)
    pool = CollectorPool([MatchEnv] * 3, workers=2, seed=11, agent_args=((16,), -0.5, True))
    try:
        assert pool.workers == 2
        got = [pool.collect(agent, 20, 0.9, seed=5, update=u) for u in (1, 2)]
    finally:
        pool.close()
    shares = [Collector([MatchEnv] * 2, 11), Collector([MatchEnv], 13)]  # environments 0-1 and 2
    for u, ro in zip((1, 2), got):
        parts = [c.collect(agent, 20, 0.9, torch.Generator().manual_seed(rollout_seed(5, u, k)))
                 for k, c in enumerate(shares)]
        for name in ("obs", "raw_obs", "actions", "log_probs", "values", "rewards", "dones", "last_values"):
            np.testing.assert_array_equal(getattr(ro, name), np.concatenate([getattr(p, name) for p in parts],
                                                                            axis=0 if name == "last_values" else 1))
    # 8-step episodes go on across updates: the time limit cuts them after steps 8 and 16, then 24, 32 and 40
    assert got[0].obs.shape == (20, 3, 3) and got[0].dones[[7, 15]].all() and got[0].dones.sum() == 2 * 3
    assert got[1].dones[[3, 11, 19]].all() and got[1].dones.sum() == 3 * 3
    assert got[0].episode_lengths == [8] * 6 and got[1].episode_lengths == [8] * 9
    assert got[0].falls == got[1].falls == 0


def test_a_failing_worker_is_reported_with_its_traceback(tmp_path):
    cfg = PPOConfig(total_steps=256, **{**SMALL, "workers": 2})
    with pytest.raises(RuntimeError, match="(?s)rollout worker 0 failed.*the simulator broke"):
        train([BrokenEnv] * 2, cfg, tmp_path / "run")


def test_worker_counts():
    from rl.rollout import resolve_workers

    assert resolve_workers(1, 4) == 1 and resolve_workers(3, 2) == 2 and resolve_workers(2, 4) == 2
    assert 1 <= resolve_workers(0, 4) <= 4
    with pytest.raises(ValueError, match="workers"):
        PPOConfig(workers=-1)


# ---- checkpoints: bad input ----------------------------------------------------------------------------------------
def _checkpoint(tmp_path, identity):
    cfg = PPOConfig(**SMALL)
    return save_checkpoint(tmp_path / "c.pt", Agent(3, 2, cfg.hidden), None, update=1, global_step=10, config=cfg,
                           identity=identity)


def test_checkpoint_round_trip(tmp_path):
    p = _checkpoint(tmp_path, {"joints": ["a", "b"], "obs_dim": 3})
    doc = load_checkpoint(p, {"joints": ("a", "b"), "obs_dim": 3})
    assert doc["global_step"] == 10 and not list(tmp_path.glob(".c.pt.*"))  # no temporary file left


def test_corrupt_checkpoint_is_a_clear_error(tmp_path):
    p = _checkpoint(tmp_path, {})
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match="c.pt.*not a readable checkpoint"):
        load_checkpoint(p)
    garbage = tmp_path / "g.pt"
    garbage.write_bytes(b"\x00\x01 not a checkpoint" * 10)
    with pytest.raises(FormatError, match="not a readable checkpoint"):
        load_checkpoint(garbage)
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.pt")


class _Evil:
    def __reduce__(self):
        return (print, ("this must never run",))


def test_checkpoint_with_code_is_refused(tmp_path, capsys):
    p = tmp_path / "evil.pt"
    torch.save({"format": "motionfix-rl-checkpoint-1", "model": _Evil()}, p)
    with pytest.raises(FormatError, match="not a readable checkpoint"):
        load_checkpoint(p)
    assert "must never run" not in capsys.readouterr().out


def test_checkpoint_from_another_skeleton_is_refused(tmp_path):
    p = _checkpoint(tmp_path, {"joints": ["root", "chest", "tail"], "obs_dim": 3})
    with pytest.raises(FormatError, match="identity.joints"):
        load_checkpoint(p, {"joints": ["root", "chest", "neck"], "obs_dim": 3})
    with pytest.raises(FormatError, match="identity.obs_dim"):
        load_checkpoint(p, {"joints": ["root", "chest", "tail"], "obs_dim": 197})
    other = tmp_path / "other.pt"
    torch.save({"format": "something-else"}, other)
    with pytest.raises(FormatError, match="not a motionfix checkpoint"):
        load_checkpoint(other)


def test_run_config_round_trip(tmp_path):
    cfg = RunConfig(ppo=PPOConfig(**SMALL))
    p = cfg.save(tmp_path / "config.json")
    assert RunConfig.load(p) == cfg
    p.write_text('{"env": {"sim_hz": 240, "bogus": 1}, "ppo": {}}')
    with pytest.raises(FormatError, match="bogus"):
        RunConfig.load(p)


def test_learning_curve_plot_draws_runs_and_evaluation_points(tmp_path):
    import cv2

    from rl.ppo import plot_learning_curve

    rows = [{"global_step": 100 * i, "mean_return": float(i), "mean_length_s": 0.1 * i} for i in range(1, 6)]
    one = cv2.imread(str(plot_learning_curve(rows, tmp_path / "one.png")))
    both = cv2.imread(str(plot_learning_curve([], tmp_path / "both.png", labels={"a": rows, "b": rows[:3]},
                                              length_points={"eval": [(200, 1.0), (400, 2.0)], "none": []})))
    assert one is not None and both is not None and one.shape == both.shape  # same canvas, legend inside it

    def has(img, bgr):  # pixels of a colour of matplotlib's cycle
        return int((np.abs(img.astype(int) - bgr).sum(-1) < 30).sum())

    orange, green = (14, 127, 255), (44, 160, 44)  # C1: the second run; C2: the evaluation points (BGR)
    assert has(one, orange) == 0 and has(one, green) == 0
    assert has(both, orange) > 50 and has(both, green) > 20
