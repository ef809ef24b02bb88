"""The imitation environment: reward oracle cases, observation invariants, episode ends, determinism, bad input."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from motionfix import rotations as rot
from rl import EnvConfig, ImitationEnv, build_reference, imitation_reward, observation_size
from rl.reward import SCALES, TERMS, WEIGHTS


@pytest.fixture(scope="module")
def env(walk):
    e = ImitationEnv(walk, EnvConfig())
    yield e
    e.close()


def _terms(env, k):
    return imitation_reward(env.sim.read().pose, env.reference_pose(k))


def _set(env, k, **override):
    """Reset the simulated character to reference sample k with some state fields replaced."""
    ref = env.reference
    state = dict(root_position=ref.root_position[k], root_rotation=ref.root_rotation[k],
                 root_linear_velocity=ref.root_linear_velocity[k], root_angular_velocity=ref.root_angular_velocity[k],
                 spherical=env._ref_sph[k], spherical_velocity=env._ref_sph_vel[k], revolute=env._ref_rev[k],
                 revolute_velocity=env._ref_rev_vel[k])
    state.update(override)
    env.sim.reset_state(**state)


def test_reward_weights_and_scales_are_the_papers():
    assert dict(zip(TERMS, WEIGHTS)) == {"pose": 0.65, "velocity": 0.1, "end_effector": 0.15, "com": 0.1}
    assert dict(zip(TERMS, SCALES)) == {"pose": 2.0, "velocity": 0.1, "end_effector": 40.0, "com": 10.0}


@pytest.mark.parametrize("k", [0, 7, 23, 37])
def test_reference_tracked_by_itself_scores_one_in_every_term(env, k):
    _set(env, k)
    t = _terms(env, k)
    for name in ("total",) + TERMS:
        assert getattr(t, name) == pytest.approx(1.0, abs=1e-9), name


def test_hinge_perturbation_lowers_pose_term_by_the_formula(env, skeleton):
    k, delta = 10, 0.3
    rev = env._ref_rev[k].copy()
    rev[list(skeleton.revolute).index("left_knee")] -= delta
    _set(env, k, revolute=rev)
    t = _terms(env, k)
    assert t.pose == pytest.approx(np.exp(-2.0 * delta ** 2), rel=1e-9)
    assert t.velocity == pytest.approx(1.0, abs=1e-12)
    assert t.end_effector < 1.0 and t.com < 1.0  # the left foot moved, and the leg's mass with it
    assert t.total == pytest.approx(sum(w * getattr(t, n) for w, n in zip(WEIGHTS, TERMS)))


def test_spherical_rotation_perturbation_is_measured_as_an_angle(env, skeleton):
    k, angle = 4, 0.2
    sph = env._ref_sph[k].copy()
    i = list(skeleton.spherical).index("neck")
    sph[i] = rot.multiply(sph[i], rot.from_rotvec(np.array([0.0, 0.0, angle])))
    _set(env, k, spherical=sph)
    assert _terms(env, k).pose == pytest.approx(np.exp(-2.0 * angle ** 2), rel=1e-7)


def test_velocity_perturbation_lowers_only_the_velocity_term(env, skeleton):
    k = 12
    vel = env._ref_sph_vel[k].copy()
    vel[list(skeleton.spherical).index("chest")] += np.array([1.0, -2.0, 0.5])
    _set(env, k, spherical_velocity=vel)
    t = _terms(env, k)
    assert t.velocity == pytest.approx(np.exp(-0.1 * (1 + 4 + 0.25)), rel=1e-9)
    assert (t.pose, t.end_effector, t.com) == pytest.approx((1.0, 1.0, 1.0), abs=1e-9)


def test_translation_lowers_end_effector_and_com_terms_exactly(env):
    k, d = 20, np.array([0.1, 0.0, -0.05])
    _set(env, k, root_position=env.reference.root_position[k] + d)
    t = _terms(env, k)
    n_ee = len(env.skeleton.end_effectors)
    assert t.end_effector == pytest.approx(np.exp(-40.0 * n_ee * d @ d), rel=1e-6)
    assert t.com == pytest.approx(np.exp(-10.0 * d @ d), rel=1e-6)
    assert (t.pose, t.velocity) == pytest.approx((1.0, 1.0), abs=1e-9)


def test_com_term_is_computed_from_the_simulated_links(env):
    """The simulated CoM equals the mass-weighted PyBullet link centres (oracle) and the reference's FK CoM."""
    import pybullet as pb

    for k in (3, 30):
        _set(env, k)

        states = pb.getLinkStates(env.sim.body, env.sim._link_list, physicsClientId=env.sim.client)
        masses = env.skeleton.masses
        oracle = (masses[:, None] * np.array([s[0] for s in states])).sum(0) / masses.sum()
        assert np.allclose(env.sim.read().pose.com, oracle, atol=1e-12)
        assert np.allclose(env.sim.read().pose.com, env.reference.com[k], atol=1e-6)


def test_observation_layout(env, skeleton):
    obs, info = env.reset(options={"start": 5})
    assert obs.shape == (observation_size(skeleton),) == (197,)
    assert obs.dtype == np.float32
    assert obs[0] == pytest.approx(env.reference.phase(5)) and 0 <= obs[0] < 1
    assert obs[1] == pytest.approx(env.reference.root_position[5, 1], abs=1e-6)
    n = len(skeleton.joints)
    rel = obs[2:2 + 3 * n].reshape(n, 3)
    quats = obs[2 + 3 * n:2 + 7 * n].reshape(n, 4)
    assert np.allclose(rel[skeleton.index("root")], 0.0, atol=1e-6)
    assert np.all(quats[:, 3] >= 0) and np.allclose(np.linalg.norm(quats, axis=1), 1.0, atol=1e-5)


def test_observation_is_invariant_to_heading_and_horizontal_position(walk):
    """Turning and moving the whole reference about the vertical axis leaves DeepMimic's state unchanged."""
    yaw = rot.from_axis_angle(np.array([0.0, 1.0, 0.0]), 1.1)
    turned = walk.replace(root_position=rot.rotate(yaw, walk.root_position) + np.array([3.0, 0.0, -2.0]),
                          root_rotation=rot.multiply(np.broadcast_to(yaw, walk.root_rotation.shape),
                                                     walk.root_rotation))
    cfg = EnvConfig(random_start=False)
    a, b = ImitationEnv(walk, cfg), ImitationEnv(turned, cfg)
    try:
        oa, _ = a.reset()
        ob, _ = b.reset()
        assert np.allclose(oa, ob, atol=2e-5)
        act = np.full(a.action_space.shape, 0.1, dtype=np.float32)
        oa, ra, *_ = a.step(act)
        ob, rb, *_ = b.step(act)
        # after a step only the contact solver (friction directions fixed in the world) breaks the symmetry
        assert np.abs(oa - ob).max() < 0.05 and ra == pytest.approx(rb, abs=5e-3)
    finally:
        a.close()
        b.close()


def test_looping_reference_repeats_with_the_cycle_displacement(walk):
    ref = build_reference(walk, 30.0, 10.0)
    c = ref.cycle_steps
    shift = walk.root_position[-1] - walk.root_position[0]
    shift[1] = 0.0
    assert np.allclose(ref.root_position[c + 3] - ref.root_position[3], shift, atol=1e-9)
    for name, v in ref.joint_rotations.items():
        if v.ndim == 2:
            assert np.all(rot.geodesic_angle(v[c + 3], v[3]) < 1e-6), name
        else:
            assert v[c + 3] == pytest.approx(v[3], abs=1e-9), name
    assert ref.n_steps >= c + int(10.0 * 30)


def test_reference_velocities_come_from_the_derivative_module(walk):
    import motionfix.derivatives as d

    m = walk.replace(loop="none", fps=30.0)  # sampled exactly at the policy rate: no resampling
    ref = build_reference(m, 30.0)
    assert ref.n_steps == m.n_frames
    assert np.allclose(ref.joint_velocities["right_knee"], d.velocity(m.joint_rotations["right_knee"], m.dt))
    assert np.allclose(ref.joint_velocities["chest"], d.angular_velocity(m.joint_rotations["chest"], m.dt, "body"))
    assert np.allclose(ref.root_linear_velocity, d.velocity(m.root_position, m.dt))


def test_deterministic_under_a_seed(walk):
    def rollout(seed):
        e = ImitationEnv(walk, EnvConfig())
        rng = np.random.default_rng(seed)
        obs, info = e.reset(seed=seed)
        out = [obs]
        for _ in range(15):
            obs, r, te, tr, _ = e.step(rng.uniform(-1, 1, e.action_space.shape).astype(np.float32))
            out.append(np.append(obs, r))
            if te or tr:
                break
        e.close()
        return info["start_step"], out

    s1, a = rollout(3)
    s2, b = rollout(3)
    assert s1 == s2 and len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b))
    starts = {rollout(s)[0] for s in range(6)}
    assert len(starts) > 1  # random phases


def test_time_limit_is_truncation_and_fall_is_termination(walk):
    e = ImitationEnv(walk, EnvConfig(episode_seconds=0.5, early_termination=False, random_start=False))
    zero = np.zeros(e.action_space.shape, dtype=np.float32)
    e.reset()
    for i in range(15):
        _, _, te, tr, info = e.step(zero)
        assert not te
    assert tr and info["time"] == pytest.approx(0.5)
    e.close()
    # open-loop PD tracking of the walk falls within a couple of seconds: a typed failure, not a truncation
    e = ImitationEnv(walk, EnvConfig(random_start=False))
    e.reset()
    for i in range(300):
        _, _, te, tr, info = e.step(zero)
        if te or tr:
            break
    assert te and not tr and info["fell"] and info["time"] < 3.0
    assert all(f"reward_{t}" in info and f"error_{t}" in info for t in TERMS)
    e.close()


def test_non_looping_reference_end_is_a_success_not_a_truncation(walk):
    """Reaching a short clip's end terminates the episode (no value follows it: PPO must not bootstrap) and is told
    from a fall by ``info["fell"]``; the time limit alone truncates."""
    short = walk.replace(loop="none").slice(0, 16)  # 0.5 s
    e = ImitationEnv(short, EnvConfig(random_start=False, early_termination=False))
    e.reset()
    steps = 0
    while True:
        steps += 1
        *_, te, tr, info = e.step(np.zeros(e.action_space.shape, dtype=np.float32))
        if te or tr:
            break
    assert te and not tr and steps == e.reference.n_steps - 1
    assert info["clip_end"] and not info["fell"]
    e.close()
    # a time limit shorter than the clip truncates (the clip goes on: bootstrap), and is no clip end
    e = ImitationEnv(short, EnvConfig(random_start=False, early_termination=False, episode_seconds=0.2))
    e.reset()
    for _ in range(6):
        *_, te, tr, info = e.step(np.zeros(e.action_space.shape, dtype=np.float32))
    assert tr and not te and not info["clip_end"] and not info["fell"]
    e.close()


def test_looping_reference_only_truncates(walk):
    """A looping reference is tiled past the time limit: its episodes end truncated, never as a clip end."""
    e = ImitationEnv(walk, EnvConfig(random_start=False, early_termination=False, episode_seconds=0.3))
    e.reset(options={"start": e.reference.cycle_steps - 1})  # the last phase: the clip's own end is 1 step away
    for _ in range(9):
        *_, te, tr, info = e.step(np.zeros(e.action_space.shape, dtype=np.float32))
        assert not info["clip_end"]
    assert tr and not te
    e.close()


def test_bad_inputs(walk):
    with pytest.raises(ValueError, match="below the ground.*frame 0|frame 0 is below the ground"):
        ImitationEnv(walk.translated([0.0, -0.3, 0.0]))
    with pytest.raises(ValueError, match="shorter than one policy step"):
        ImitationEnv(walk.slice(0, 1))
    two_fast = walk.replace(fps=120.0).slice(0, 2)  # 1/120 s < 1/30 s
    with pytest.raises(ValueError, match="shorter than one policy step"):
        ImitationEnv(two_fast)
    with pytest.raises(ValueError, match="multiple of policy_hz"):
        EnvConfig(sim_hz=240, policy_hz=70)
    with pytest.raises(ValueError, match="episode_seconds"):
        EnvConfig(episode_seconds=0)
    e = ImitationEnv(walk, EnvConfig(random_start=False))
    e.reset()
    with pytest.raises(ValueError, match="action must have shape"):
        e.step(np.zeros(5))
    with pytest.raises(ValueError, match="outside the reference"):
        e.reset(options={"start": 10_000})
    e.close()


def test_absolute_actions_hold_the_reference_pose_when_given_it(walk, skeleton):
    """With absolute targets, the action that encodes the reference pose gives the same PD targets as residual 0."""
    cfg = EnvConfig(random_start=False, residual_actions=False)
    e = ImitationEnv(walk, cfg)
    e.reset()
    k = 1
    sph, rev = e._ref_sph[k], e._ref_rev[k]
    a = np.zeros(e.action_space.shape)
    a[e._act_sph] = rot.to_rotvec(sph) / np.pi
    a[e._act_rev] = rev / np.pi
    q, r = e.pd_targets(a, k)
    assert np.all(rot.geodesic_angle(q, sph) < 1e-9) and np.allclose(r, rev)
    res = ImitationEnv(walk, dataclasses.replace(cfg, residual_actions=True))
    q0, r0 = res.pd_targets(np.zeros(res.action_space.shape), k)
    assert np.all(rot.geodesic_angle(q0, sph) < 1e-12) and np.allclose(r0, rev)
    e.close()
    res.close()


def test_velocity_targets_make_the_pd_follow_the_reference_closer(walk):
    """With the reference joint velocities as PD target velocities, the damping no longer pulls the joints toward
    rest: zero-residual tracking from the same 10 starts stays closer to the reference (pose term, summed over the
    first 6 steps), and the joint velocities follow the reference's."""
    def track(cfg):
        e = ImitationEnv(walk, cfg)
        pose, vel = 0.0, 0.0
        for k0 in range(0, 30, 3):
            e.reset(options={"start": k0})
            for _ in range(6):
                _, _, term, trunc, info = e.step(np.zeros(e.action_space.shape))
                pose += info["reward_pose"]
                vel += info["error_velocity"]
                if term or trunc:
                    break
        e.close()
        return pose, vel
    plain_pose, plain_vel = track(EnvConfig(early_termination=False))
    ff_pose, ff_vel = track(EnvConfig(early_termination=False, velocity_targets=True))
    assert ff_pose > 1.1 * plain_pose and ff_vel < plain_vel


def test_policy_identity_tells_velocity_targets_apart(skeleton, tmp_path):
    from motionfix.errors import FormatError
    from rl.imitate import policy_identity
    from rl.ppo import Agent, load_checkpoint, save_checkpoint
    from rl.config import PPOConfig

    ff = policy_identity(skeleton, EnvConfig(velocity_targets=True))
    plain = policy_identity(skeleton, EnvConfig())
    assert "velocity_targets" not in plain  # the identity of runs made before the option is unchanged
    path = save_checkpoint(tmp_path / "c.pt", Agent(3, 2, (8,)), None, update=1, global_step=1, config=PPOConfig(),
                           identity=ff)
    assert load_checkpoint(path, ff)["update"] == 1
    with pytest.raises(FormatError, match="velocity_targets"):
        load_checkpoint(path, plain)


def test_passes_gymnasium_env_checker(walk):
    """Gymnasium's own checker: spaces, reset/step signatures, seeding determinism, dtypes."""
    import warnings

    from gymnasium.utils.env_checker import check_env

    e = ImitationEnv(walk)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*infinity.*")  # DeepMimic's state is unbounded by design
        check_env(e, skip_render_check=True)
    e.close()
