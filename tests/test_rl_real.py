"""Short non-looping clips (issue 30): the evaluation's share of the clip completed, the raw and cleaned reference
builder and the ``imitate ESTIMATE --clean`` library function (:mod:`motionfix.app.imitation`), and the benchmark's
clip set (``benchmarks/_real_refs.py``)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

import motionfix as mf
from rl import EnvConfig, ImitationEnv, PPOConfig
from rl.imitate import completed_share, evaluate, imitate

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import _real_refs  # noqa: E402

from motionfix.app import imitation  # noqa: E402

TINY = dict(num_envs=1, workers=1, rollout_steps=64, minibatches=2, total_steps=64)


def test_completed_share_counts_the_steps_run_without_a_fall():
    # a 31-sample clip (30 steps) from frame 0: to its end, a fall at step 15, a fall on the last step
    assert completed_share(0, 30, False, 31, 300, loop=False) == 1.0
    assert completed_share(0, 15, True, 31, 300, loop=False) == pytest.approx(14 / 30)
    assert completed_share(0, 30, True, 31, 300, loop=False) == pytest.approx(29 / 30)
    # from a later start, only what was left of the clip counts; a time limit before the clip's end is all there is
    assert completed_share(10, 30, False, 31, 300, loop=False) == 1.0
    assert completed_share(0, 9, False, 31, 9, loop=False) == 1.0
    # a looping clip runs to the time limit
    assert completed_share(5, 65, False, 400, 60, loop=True) == 1.0
    assert completed_share(5, 35, True, 400, 60, loop=True) == pytest.approx(29 / 60)


def _run(tmp_path, motion, env_cfg, name):
    imitate(motion, tmp_path / name, env_cfg, PPOConfig.imitation(**TINY))
    return tmp_path / name


def test_evaluation_of_a_short_clip_reports_completion_and_tells_clip_ends_from_falls(walk, tmp_path):
    short = walk.replace(loop="none").slice(0, 16)  # 0.5 s, non-looping
    run = _run(tmp_path, short, EnvConfig(velocity_targets=True, early_termination=False), "short")
    ev = evaluate(run, episodes=2)
    # every episode reaches the clip's end (terminated there) and none of them is a fall
    assert ev.falls == 0 and ev.completed == (1.0, 1.0) and ev.all_completed
    clip_s = (ImitationEnv(short).reference.n_steps - 1) / 30  # (the walk's fps is not exactly 30)
    assert ev.clip_seconds == pytest.approx(clip_s) and ev.episode_seconds == pytest.approx((clip_s, clip_s))
    d = ev.as_dict()
    assert d["mean_completed"] == 1.0 and d["all_completed"] and d["clip_seconds"] == pytest.approx(clip_s)
    # the video of the first episode: the reference's skeleton beside the simulated character's, one frame a step
    import cv2

    video = tmp_path / "beside.webm"
    evaluate(run, episodes=1, video=video, beside_reference=True)
    cap = cv2.VideoCapture(str(video))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    assert len(frames) == round(clip_s * 30) + 1 and frames[0].shape == (360, 720, 3)
    left, right = frames[0][:, :360].astype(float), frames[0][:, 360:].astype(float)
    assert left.std() > 1 and right.std() > 1  # two drawn panels
    # an untrained policy with zero PD target velocities falls on the walk played once (1.3 s): a share below 1
    once = walk.replace(loop="none")
    run = _run(tmp_path, once, EnvConfig(velocity_targets=False), "falls")
    ev = evaluate(run, episodes=1)
    assert ev.falls == 1 and not ev.all_completed
    steps = ImitationEnv(once).reference.n_steps - 1
    assert ev.completed[0] == pytest.approx((round(ev.episode_seconds[0] * 30) - 1) / steps)
    assert 0 < ev.completed[0] < 1


def test_place_on_floor_puts_the_fitted_ground_at_zero(walk):
    lifted = walk.translated([0.0, 0.07, 0.0])
    placed, info = imitation.place_on_floor(lifted)
    assert info["offset_m"] == pytest.approx(-0.07, abs=0.01)
    assert np.allclose(placed.root_position - lifted.root_position, [0.0, info["offset_m"], 0.0])
    # only moved: rotations untouched
    assert all(np.array_equal(placed.joint_rotations[k], lifted.joint_rotations[k]) for k in lifted.joint_rotations)


def test_imitate_estimate_cleans_first_and_trains_on_the_cleaned_reference(walk, tmp_path):
    noisy = walk.replace(loop="none").slice(0, 30).translated([0.0, 0.05, 0.0])
    src = tmp_path / "estimate.txt"
    mf.save(noisy, src)
    run = tmp_path / "run"
    res = imitation.imitate_estimate(src, run, clean=True, report=False, ppo_config=PPOConfig.imitation(**TINY))
    assert res.global_step == 64
    summary = json.loads((run / "cleaned.txt.clean.json").read_text())
    assert summary["status"] == "converged"
    assert (run / "cleaned.txt.config.toml").exists()
    # the run trains on the cleaned motion, which sits on the floor
    ref = mf.load(run / "reference.txt")
    assert ref.allclose(mf.load(run / "cleaned.txt"), atol=1e-6)
    assert abs(float(ref.kinematics.lowest_points.min())) < 0.01
    # raw: placed on the floor, nothing else; a resume continues on the run's own reference
    raw_run = tmp_path / "raw"
    imitation.imitate_estimate(src, raw_run, clean=False, ppo_config=PPOConfig.imitation(**TINY))
    assert json.loads((raw_run / "placed.json").read_text())["offset_m"] == pytest.approx(-0.05, abs=0.01)
    res = imitation.imitate_estimate(None, raw_run, resume=True,
                                      ppo_config=PPOConfig.imitation(**{**TINY, "total_steps": 128}))
    assert res.global_step == 128


def test_clip_set_is_real_short_and_reachable():
    assert len(_real_refs.CLIPS) >= 4
    for clip in _real_refs.CLIPS.values():
        path = _real_refs.DATA / clip.path
        if not path.exists():
            pytest.skip(f"{path}: the shared data folder is not on this machine")
        m = _real_refs.load_clip(clip)
        assert 2.0 <= m.duration <= 8.0, clip.name


def test_report_imitation_section_shows_the_policy_video_and_its_evaluation(tmp_path):
    from motionfix.errors import FormatError
    from motionfix.report.page import POLICY_EVAL, POLICY_VIDEO, imitation_html

    run = tmp_path / "run"
    run.mkdir()
    row = {"update": 1, "global_step": 4096, "mean_return": 10.0, "mean_length_s": 1.0, "seconds": 60.0,
           "falls": 3, "episodes": 5, **{f"reward_{t}": 0.5 for t in ("pose", "velocity", "end_effector", "com")}}
    (run / "log.json").write_text(json.dumps({"rows": [row]}))
    plain = imitation_html(run)
    assert "<video" not in plain and "Evaluation" not in plain  # a run folder without them: the curves alone
    ev = {"episodes": 3, "mean_completed": 0.5, "mean_episode_seconds": 2.0, "clip_seconds": 4.0, "falls": 3,
          "mean_return": 20.0, "reward_pose": 0.6}
    (run / POLICY_EVAL).write_text(json.dumps(ev))
    (run / POLICY_VIDEO).write_bytes(b"\x1aE\xdf\xa3")
    html = imitation_html(run)
    assert f'src="{(run / POLICY_VIDEO).as_posix()}"' in html and "Policy beside the reference" in html
    assert "50% of the clip completed without a fall" in html and "(2.00 of 4.00 s), 3 falls" in html
    (run / POLICY_EVAL).write_text("{}")
    with pytest.raises(FormatError, match="not an evaluation result"):
        imitation_html(run)


def test_benchmark_stops_a_run_only_right_after_a_checkpoint(tmp_path):
    import bench_rl_real as bench
    from _rl_runs import CheckpointEvals, StopRun

    ppo = PPOConfig.imitation(**bench.REAL_PPO)  # 4096 samples per update, a checkpoint every 10
    cb = CheckpointEvals(tmp_path, eval_every=0, ppo=ppo, budget_s=100.0, start_update=10)
    for update in range(11, 21):  # 41 s an update: past the budget at update 13, but no checkpoint after it yet
        cb({"update": update, "global_step": update * 4096, "steps_per_s": 100.0})
    with pytest.raises(StopRun):
        cb({"update": 21, "global_step": 21 * 4096, "steps_per_s": 100.0})  # update 20's checkpoint is on disk
    # a resumed run never stops before it has written a checkpoint of its own
    cb = CheckpointEvals(tmp_path, eval_every=0, ppo=ppo, budget_s=1.0, start_update=20)
    cb({"update": 21, "global_step": 21 * 4096, "steps_per_s": 100.0})
    with pytest.raises(ValueError, match="multiple of checkpoint_every=10, got 15"):
        CheckpointEvals(tmp_path, eval_every=15, ppo=ppo)


def test_benchmark_stops_at_the_first_checkpoint_that_completes_the_clip(walk, tmp_path):
    from _rl_runs import CheckpointEvals, StopRun

    ppo = PPOConfig.imitation(**TINY, checkpoint_every=1)
    short = walk.replace(loop="none").slice(0, 16)  # completed by any policy without early termination
    done = _run(tmp_path, short, EnvConfig(velocity_targets=True, early_termination=False), "short")
    falls = _run(tmp_path, walk.replace(loop="none"), EnvConfig(velocity_targets=False), "falls")
    row = {"update": 2, "global_step": 128, "steps_per_s": 100.0}  # update 1's checkpoint is on disk
    CheckpointEvals(done, eval_every=1, ppo=ppo)(row)  # evaluated, but without until_completed no stop
    assert json.loads((done / "evals.json").read_text())[0]["all_completed"]
    CheckpointEvals(falls, eval_every=1, ppo=ppo, until_completed=True)(row)  # evaluated: it falls, so training goes on
    ev = json.loads((falls / "evals.json").read_text())
    assert len(ev) == 1 and ev[0]["falls"] == 3 and not ev[0]["all_completed"] and ev[0]["global_step"] == 64
    (done / "evals.json").unlink()
    with pytest.raises(StopRun, match="update 1 completes 3/3"):
        CheckpointEvals(done, eval_every=1, ppo=ppo, until_completed=True)(row)


def test_benchmark_compares_raw_and_cleaned_at_equal_samples():
    import bench_rl_real as bench

    def run(*updates):
        return {"checkpoint_evals": [{"update": u, "completed": u / 100, "falls": 0, "global_step": u}
                                     for u in updates]}
    eq = bench.equal_samples({"cleaned": run(20, 40, 60), "raw": run(20, 40)})
    assert eq["cleaned"]["update"] == eq["raw"]["update"] == 40
    assert bench.equal_samples({"cleaned": run(20), "raw": None}) is None
