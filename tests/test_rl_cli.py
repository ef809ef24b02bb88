"""End to end: ``motionfix imitate`` / ``play`` / ``track`` on the real simulator, and their bad-input errors."""
from __future__ import annotations

import json

import numpy as np
import pytest

import motionfix as mf
from motionfix.app.cli import main
from rl import TrackConfig, track


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    run = tmp_path_factory.mktemp("rl") / "walk_run"
    code = main(["imitate", "example:walk", "--steps", "256", "--envs", "1", "--rollout", "128", "--out", str(run)])
    assert code == 0
    return run


def test_imitate_writes_a_complete_run_folder(run_dir):
    for name in ("reference.txt", "config.json", "checkpoint.pt", "log.csv", "log.json", "learning_curve.png"):
        assert (run_dir / name).stat().st_size > 0, name
    rows = json.loads((run_dir / "log.json").read_text())["rows"]
    assert [r["update"] for r in rows] == [1, 2] and rows[-1]["global_step"] == 256
    assert 0 < rows[-1]["reward_pose"] <= 1 and 0 < rows[-1]["reward_com"] <= 1
    assert mf.load(run_dir / "reference.txt").allclose(mf.load("example:walk"), atol=1e-9)


def test_report_shows_the_imitation_runs_learning_curves(run_dir, tmp_path, capsys):
    ref = str(run_dir / "reference.txt")
    out = tmp_path / "report.html"
    assert main(["report", ref, ref, "-o", str(out), "--imitation", str(run_dir)]) == 0
    html = out.read_text()
    assert html.count("<path") > 0 and all(f'data-plot="imitation-{k}"' in html for k in ("return", "length"))
    rows = json.loads((run_dir / "log.json").read_text())["rows"]
    assert f"{rows[-1]['global_step']} environment steps in {len(rows)} updates" in html
    assert f"pose {np.mean([r['reward_pose'] for r in rows]):.3f}" in html  # the last (here: both) updates' mean
    capsys.readouterr()
    (tmp_path / "empty").mkdir()
    for bad, message in ((tmp_path / "missing", "no such run folder"), (tmp_path / "empty", "no training log")):
        assert main(["report", ref, ref, "-o", str(tmp_path / "bad.html"), "--imitation", str(bad)]) == 1
        assert message in capsys.readouterr().err and not (tmp_path / "bad.html").exists()
    (tmp_path / "empty" / "log.json").write_text('{"rows": [{"update": 1}]}')
    assert main(["report", ref, ref, "-o", str(tmp_path / "bad.html"), "--imitation", str(tmp_path / "empty")]) == 1
    assert "not a motionfix training log" in capsys.readouterr().err


def test_resume_continues_the_run(run_dir, tmp_path):
    import shutil

    run = tmp_path / "resumed"
    shutil.copytree(run_dir, run)
    assert main(["imitate", "example:walk", "--steps", "512", "--envs", "1", "--rollout", "128", "--out", str(run),
                 "--resume"]) == 0
    rows = json.loads((run / "log.json").read_text())["rows"]
    assert [r["update"] for r in rows] == [1, 2, 3, 4]


def test_play_reports_episodes_and_writes_a_video(run_dir, tmp_path, capsys):
    video = tmp_path / "walk.avi"
    assert main(["play", str(run_dir), "--episodes", "2", "--video", str(video), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["episodes"] == 2 and 0 < d["mean_episode_seconds"] <= 10 and 0 <= d["falls"] <= 2
    assert all(0 <= d[f"reward_{t}"] <= 1 for t in ("pose", "velocity", "end_effector", "com"))
    import cv2

    cap = cv2.VideoCapture(str(video))
    ok, frame = cap.read()
    assert ok and frame.shape == (240, 320, 3) and frame.std() > 1  # a real picture, not a blank frame
    assert not list(tmp_path.glob(".*partial*"))


def test_play_refuses_a_corrupt_checkpoint(run_dir, tmp_path, capsys):
    import shutil

    run = tmp_path / "broken"
    shutil.copytree(run_dir, run)
    ck = run / "checkpoint.pt"
    ck.write_bytes(ck.read_bytes()[:1000])
    assert main(["play", str(run)]) == 1
    err = capsys.readouterr().err
    assert "checkpoint.pt" in err and "not a readable checkpoint" in err


def test_play_refuses_a_checkpoint_from_another_skeleton(run_dir, tmp_path, capsys):
    import shutil

    import torch

    run = tmp_path / "foreign"
    shutil.copytree(run_dir, run)
    doc = torch.load(run / "checkpoint.pt", weights_only=True)
    doc["identity"]["joints"] = ["root", "spine", "head"]
    doc["identity"]["skeleton"] = "smpl"
    torch.save(doc, run / "checkpoint.pt")
    assert main(["play", str(run)]) == 1
    err = capsys.readouterr().err
    assert "checkpoint was made for" in err and "smpl" in err


def test_imitate_refuses_a_motion_below_the_ground(walk, tmp_path, capsys):
    sunk = tmp_path / "sunk.txt"
    mf.save(walk.translated([0.0, -0.4, 0.0]), sunk)
    assert main(["imitate", str(sunk), "--steps", "128", "--out", str(tmp_path / "r")]) == 1
    assert "below the ground" in capsys.readouterr().err
    assert not (tmp_path / "r" / "checkpoint.pt").exists()


def test_imitate_refuses_a_motion_shorter_than_one_policy_step(walk, tmp_path, capsys):
    short = tmp_path / "short.txt"
    mf.save(walk.replace(fps=120.0).slice(0, 2), short)  # 1/120 s
    for cmd in (["imitate", str(short), "--steps", "128", "--out", str(tmp_path / "r")], ["track", str(short)]):
        assert main(cmd) == 1
        err = capsys.readouterr().err
        assert "short.txt" in err and "shorter than one policy step" in err


def test_track_cli_json(capsys):
    assert main(["track", "example:walk", "--seconds", "0.5", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["seconds"] == pytest.approx(0.5) and d["mean_force_bw"] > 0 and d["body_weight_n"] == pytest.approx(
        mf.Skeleton.humanoid().total_mass * 9.81)


def test_track_floating_motion_needs_its_weight_carried(walk):
    """A reference hovering 25 cm above the ground can only be followed if the helper carries the whole weight."""
    ground = track(walk, TrackConfig(seconds=1.0))
    hover = track(walk.translated([0.0, 0.25, 0.0]), TrackConfig(seconds=1.0))
    assert hover.force[:, 1].mean() / hover.body_weight == pytest.approx(1.0, abs=0.05)
    assert ground.force[:, 1].mean() / ground.body_weight < 0.85  # the feet carry part of the weight
    assert hover.mean_force_bw > ground.mean_force_bw + 0.2
    assert ground.reward["total"] > 0.8 and ground.non_foot_contacts == 0
    assert ground.force.shape == (240, 3) and not ground.force.flags.writeable


def test_track_noisy_motion_needs_more_help_than_clean(walk):
    from motionfix.noise import corrupt

    noisy = corrupt(walk, seed=0)
    low = noisy.kinematics.lowest_points[0].min()
    noisy = noisy.translated([0.0, max(0.0, -low), 0.0])
    clean = track(walk, TrackConfig(seconds=1.0))
    bad = track(noisy, TrackConfig(seconds=1.0))
    assert bad.mean_force_bw > clean.mean_force_bw + 0.2
    assert bad.reward["total"] < clean.reward["total"] - 0.2


def test_commands_have_help(capsys):
    for cmd in ("imitate", "play", "track"):
        with pytest.raises(SystemExit) as e:
            main([cmd, "--help"])
        assert e.value.code == 0
        assert cmd in capsys.readouterr().out


@pytest.mark.slow
def test_imitation_learning_improves_return_on_the_walk(walk, tmp_path):
    """A few minutes of PPO on the shipped walk: episodes get longer and return rises (benchmarks/rl_learning.md has
    the full curves)."""
    from rl import EnvConfig, PPOConfig, imitate

    res = imitate(walk, tmp_path / "run", EnvConfig(), PPOConfig(total_steps=32768, num_envs=2, rollout_steps=1024,
                                                                 minibatches=8, seed=0))
    rows = [r for r in res.rows if r["episodes"]]
    first = np.mean([r["mean_return"] for r in rows[:3]])
    last = np.mean([r["mean_return"] for r in rows[-3:]])
    assert last > first + 0.5
    assert np.mean([r["mean_length_s"] for r in rows[-3:]]) > np.mean([r["mean_length_s"] for r in rows[:3]])


def test_imitate_options_reach_the_run_config(tmp_path, capsys):
    from rl.config import PPOConfig, RunConfig

    common = ["imitate", "example:walk", "--steps", "128", "--envs", "1", "--rollout", "128", "--out"]
    assert main(common + [str(tmp_path / "default")]) == 0
    cfg = RunConfig.load(tmp_path / "default" / "config.json")
    assert cfg.env.velocity_targets and cfg.ppo.desired_kl == 0.03  # the long benchmark's recipe
    recipe = PPOConfig.imitation()
    assert (cfg.ppo.gamma, cfg.ppo.init_log_std, cfg.ppo.rollout_steps) == (recipe.gamma, recipe.init_log_std, 128)
    assert main(common + [str(tmp_path / "deepmimic"), "--no-velocity-targets", "--desired-kl", "0"]) == 0
    cfg = RunConfig.load(tmp_path / "deepmimic" / "config.json")
    assert not cfg.env.velocity_targets and cfg.ppo.desired_kl is None
    capsys.readouterr()
    assert main(common + [str(tmp_path / "bad"), "--desired-kl", "-1"]) == 1
    assert "--desired-kl must be >= 0" in capsys.readouterr().err and not (tmp_path / "bad").exists()


def test_imitate_clean_cleans_then_trains_and_play_reports_the_share_completed(tmp_path, capsys):
    """``motionfix imitate ESTIMATE --clean``: RUN holds the cleaned reference with its config, summary and
    report, and trains on it; ``play`` reports how much of the clip was completed from frame 0."""
    src = tmp_path / "estimate.txt"
    mf.save(mf.load("example:walk").translated([0.0, 0.05, 0.0]), src)  # floating 5 cm, as estimates do
    run = tmp_path / "run"
    assert main(["imitate", str(src), "--clean", "--frames", "0", "30", "--steps", "128", "--envs", "1",
                 "--rollout", "128", "--out", str(run)]) == 0
    for name in ("cleaned.txt", "cleaned.txt.config.toml", "cleaned.txt.clean.json", "cleaned.report.html",
                 "reference.txt", "checkpoint.pt"):
        assert (run / name).stat().st_size > 0, name
    ref = mf.load(run / "reference.txt")
    assert ref.n_frames == 30 and abs(float(ref.kinematics.foot_points[..., 1].min())) < 0.01  # on the floor
    summary = json.loads((run / "cleaned.txt.clean.json").read_text())
    assert summary["status"] == "converged" and "figures" in summary
    capsys.readouterr()
    assert main(["play", str(run), "--episodes", "1"]) == 0
    assert "clip completed:" in capsys.readouterr().out
    assert main(["imitate", str(src), "--clean-config", "x.toml", "--steps", "8", "--out", str(tmp_path / "r2")]) == 1
    assert "--clean-config configures --clean" in capsys.readouterr().err
