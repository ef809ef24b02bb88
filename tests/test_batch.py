"""motionfix batch: the local engine, the manifest (resume, retry, no loss), bad input, Ctrl-C, disk full, the page.

Clips are the shipped PyBullet clips corrupted by :func:`motionfix.noise.corrupt`. The cleaner is the real
``trajopt.clean`` where the test is about cleaning, and the real Savitzky-Golay baseline (milliseconds per clip) where
the test is about the batch machinery, so that the default run stays short.
"""
from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import motionfix as mf
from motionfix.app.batch import REASONS, Manifest, clean_many, read_records
from motionfix.noise import corrupt

FAST = "motionfix.baselines:savgol"


def make_clips(d: Path, names=("walk", "run"), level: float = 1.0) -> list[Path]:
    d.mkdir(parents=True, exist_ok=True)
    out = []
    for i, n in enumerate(names):
        p = d / f"{n}.txt"
        mf.save(corrupt(mf.load(mf.example_path(n)), seed=i, level=level), p)
        out.append(p)
    return out


def by_input(records):
    return {Path(r["input"]).name: r for r in records}


def temp_files(d: Path) -> list[Path]:
    return [p for p in d.rglob(".*.tmp")]


def test_local_trajopt_batch_outputs_manifest_and_rerun(tmp_path):
    inp = tmp_path / "in"
    make_clips(inp, ("walk", "run"))
    (inp / "broken.txt").write_text('{"Loop": "wrap", "Frames": [[0.03, 1, 2]]}')
    (inp / "notes.xyz").write_text("not a motion")
    out = tmp_path / "out"
    res = clean_many(inp, out, engine="local", workers=2, show_progress=False)
    recs = by_input(res.records)
    assert set(recs) == {"walk.txt", "run.txt", "broken.txt", "notes.xyz"}
    assert any(recs[f"{n}.txt"]["status"] == "ok" for n in ("walk", "run"))
    for name in ("walk", "run"):
        r = recs[f"{name}.txt"]
        if r["status"] != "ok":  # the optimiser's verdict is recorded, and nothing is written
            assert r["reason"] == "unconverged" and r["clean_status"] != "converged", r
            assert not (out / f"{name}.txt").exists() and not (out / f"{name}.metrics.json").exists()
            continue
        assert r["clean_status"] == "converged", r
        cleaned = mf.load(out / f"{name}.txt")
        assert cleaned.n_frames == mf.load(inp / f"{name}.txt").n_frames
        doc = json.loads((out / f"{name}.metrics.json").read_text())
        assert doc["metrics"] == r["metrics"]
        # the cleaner's job: much less jitter after than before
        assert r["metrics"]["after"]["jitter_m_per_s3"] < 0.5 * r["metrics"]["before"]["jitter_m_per_s3"]
    assert recs["broken.txt"]["reason"] == "format_error" and "44 columns" in recs["broken.txt"]["error"]
    assert recs["notes.xyz"]["reason"] == "format_error" and ".xyz" in recs["notes.xyz"]["error"]
    assert "broken.txt" in recs["broken.txt"]["error"]
    assert len(read_records(res.manifest)) == 4  # one line per clip
    page = (out / "index.html").read_text()
    assert "broken.txt" in page and all(r["files"]["metrics"] in page for r in res.ok)
    assert "http://" not in page.replace('xmlns="http://www.w3.org/2000/svg"', "")  # self-contained
    # failures are listed first on the page
    first_ok = next(r for r in res.records if r["status"] == "ok")["files"]["metrics"]
    assert page.index("broken.txt") < page.index(first_ok)
    assert "format_error: 2" in res.summary() and f"ok {len(res.ok)}, failed {len(res.failed)}" in res.summary()

    # the serial engine (in this process) writes the same bytes as the process pool
    serial = clean_many(inp, tmp_path / "serial", engine="serial", show_progress=False)
    assert [r["outputs_sha256"] for r in serial.records] == [r["outputs_sha256"] for r in res.records]
    for r in res.ok:
        for name in r["files"].values():
            assert (out / name).read_bytes() == (tmp_path / "serial" / name).read_bytes(), name

    # rerun: nothing to do; the failures stay recorded and are not retried
    again = clean_many(inp, out, engine="local", workers=2, show_progress=False)
    assert again.ran == [] and len(again.skipped) == len(res.ok) and len(again.skipped_failed) == len(res.failed)
    assert len(read_records(res.manifest)) == 4


def test_rerun_skips_done_reruns_changed_and_retries_only_failures(tmp_path):
    inp = tmp_path / "in"
    clips = make_clips(inp, ("walk", "run", "kick"))
    bad = inp / "bad.txt"
    bad.write_text("{oops")
    out = tmp_path / "out"
    first = clean_many(inp, out, engine="serial", cleaner=FAST, show_progress=False)
    assert len(first.ok) == 3 and len(first.failed) == 1
    walk_out = (out / "walk.txt").read_bytes()

    # touched but identical input: still up to date (content hash decides)
    os.utime(clips[0], ns=(time.time_ns(), time.time_ns()))
    r = clean_many(inp, out, engine="serial", cleaner=FAST, show_progress=False)
    assert r.ran == [] and len(r.skipped) == 3

    # a changed input, and an output that went missing, are redone; nothing else
    mf.save(corrupt(mf.load(mf.example_path("run")), seed=7), clips[1])
    (out / "kick.metrics.json").unlink()
    r = clean_many(inp, out, engine="serial", cleaner=FAST, show_progress=False)
    assert sorted(Path(p).name for p in r.ran) == ["kick.txt", "run.txt"]
    assert (out / "walk.txt").read_bytes() == walk_out

    # a corrupted output is detected by its recorded hash
    (out / "walk.txt").write_text("{}")
    r = clean_many(inp, out, engine="serial", cleaner=FAST, show_progress=False)
    assert [Path(p).name for p in r.ran] == ["walk.txt"] and (out / "walk.txt").read_bytes() == walk_out

    # --retry-failed reruns the failure only
    bad.write_text("{still bad")  # same reason, new content: a changed input runs anyway
    r = clean_many(inp, out, engine="serial", cleaner=FAST, show_progress=False)
    assert [Path(p).name for p in r.ran] == ["bad.txt"]
    r = clean_many(inp, out, engine="serial", cleaner=FAST, show_progress=False)
    assert r.ran == [] and [Path(p).name for p in r.skipped_failed] == ["bad.txt"]
    r = clean_many(inp, out, engine="serial", cleaner=FAST, retry_failed=True, show_progress=False)
    assert [Path(p).name for p in r.ran] == ["bad.txt"]

    # a clip that fails now loses the outputs an earlier run wrote for it; a file the batch did not write stays
    (out / "bad.metrics.json").write_text("mine")
    kick_input = clips[2].read_bytes()
    clips[2].write_text("{broken")
    r = clean_many(inp, out, engine="serial", cleaner=FAST, show_progress=False)
    assert [Path(p).name for p in r.ran] == ["kick.txt"] and by_input(r.records)["kick.txt"]["reason"] == "format_error"
    assert not (out / "kick.txt").exists() and not (out / "kick.metrics.json").exists()
    assert (out / "bad.metrics.json").read_text() == "mine"
    clips[2].write_bytes(kick_input)

    # a different config makes everything out of date
    r = clean_many(inp, out, engine="serial", cleaner="motionfix.baselines:gaussian", show_progress=False)
    assert len(r.ran) == 4
    # the manifest keeps one record per input after each run
    assert sorted(Path(x["input"]).name for x in read_records(first.manifest)) == [
        "bad.txt", "kick.txt", "run.txt", "walk.txt"]


def test_hung_clip_is_killed_and_recorded_others_go_on(tmp_path):
    inp = tmp_path / "in"
    make_clips(inp, ("walk",))
    # a long clip (about 18000 frames) that the real optimiser cannot finish within the limit: about 50 s at the
    # ~350 frames/s measured for kinematic + dynamics (a 9000-frame clip came within 10 s of the limit)
    from motionfix.resample import resample

    long = resample(corrupt(mf.load(mf.example_path("getup_faceup")), seed=3), 4800.0)
    mf.save(long, inp / "long.txt")
    fast_dir = tmp_path / "fast"
    make_clips(fast_dir, ("run",))
    t0 = time.perf_counter()
    res = clean_many([inp / "long.txt", fast_dir / "run.txt"], tmp_path / "out", engine="local", workers=2,
                     time_limit=15.0, show_progress=False)
    recs = by_input(res.records)
    assert recs["long.txt"]["status"] == "failed" and recs["long.txt"]["reason"] == "timeout"
    assert "15 s" in recs["long.txt"]["error"] and "long.txt" in recs["long.txt"]["error"]
    # the other clip ran to its end (whatever the optimiser's verdict on it)
    assert recs["run.txt"]["reason"] in (None, "unconverged") and recs["run.txt"]["clean_status"] is not None
    assert not (tmp_path / "out" / "long.txt").exists()
    assert time.perf_counter() - t0 < 120


def _worker_pids() -> list[int]:
    """Pids of this process's multiprocessing spawn workers (not the resource tracker)."""
    me = os.getpid()
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ")
        except (OSError, ValueError, IndexError):
            continue
        if ppid == me and b"spawn_main" in cmd and b"resource_tracker" not in cmd:
            pids.append(int(d.name))
    return pids


def test_killed_worker_clip_is_redone_nothing_lost_or_duplicated(tmp_path):
    inp = tmp_path / "in"
    make_clips(inp, ("walk", "run"))
    for k in range(8):
        mf.save(corrupt(mf.load(mf.example_path("walk")), seed=k), inp / f"walk{k}.txt")
    out = tmp_path / "out"
    box = {}

    def go():
        box["result"] = clean_many(inp, out, engine="local", workers=2, cleaner=FAST, show_progress=False)

    th = threading.Thread(target=go)
    th.start()
    manifest = out / "manifest.jsonl"
    deadline = time.time() + 120
    killed = None
    while time.time() < deadline and th.is_alive():
        if manifest.exists() and read_records(manifest):  # workers are warm and busy with the next clips
            pids = _worker_pids()
            if pids:
                killed = pids[0]
                os.kill(killed, signal.SIGKILL)
                break
        time.sleep(0.05)
    th.join(300)
    assert killed is not None and not th.is_alive()
    res = box["result"]
    names = [Path(r["input"]).name for r in read_records(manifest)]
    assert sorted(names) == sorted(p.name for p in inp.iterdir())  # each clip exactly once
    assert all(r["status"] == "ok" for r in res.records), [r["error"] for r in res.failed]
    assert max(r["attempts"] for r in res.records) >= 2  # the lost clip was run again
    for r in res.ok:
        mf.load(out / r["output"])
    assert temp_files(out) == []


def test_a_pool_that_breaks_between_clips_is_rebuilt(tmp_path, monkeypatch):
    """A worker that dies after its clip finished fails no future; the pool's next submit raises BrokenProcessPool
    instead. The engine must rebuild the pool and queue the clip again (it had raised out of the run, measured under
    load: the killed-worker test above hit it). Here the first pool's third submit raises."""
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    from motionfix.app.batch import engines

    pools = []

    class BreaksOnce(ProcessPoolExecutor):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            self.submits = 0
            pools.append(self)

        def submit(self, *a, **k):
            self.submits += 1
            if len(pools) == 1 and self.submits == 3:
                raise BrokenProcessPool("a worker died between clips")
            return super().submit(*a, **k)

    monkeypatch.setattr(engines, "ProcessPoolExecutor", BreaksOnce)
    inp = tmp_path / "in"
    make_clips(inp, ("walk", "run", "jump", "kick", "punch"))
    res = clean_many(inp, tmp_path / "out", engine="local", workers=1, cleaner=FAST, show_progress=False)
    assert len(pools) == 2  # rebuilt once
    names = [Path(r["input"]).name for r in res.records]
    assert sorted(names) == sorted(p.name for p in inp.iterdir())  # each clip exactly once
    assert all(r["status"] == "ok" for r in res.records), [r["error"] for r in res.failed]


def test_bad_inputs_are_recorded_per_clip(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    make_clips(a, ("walk",))
    make_clips(b, ("walk", "run"))
    (tmp_path / "empty.txt").write_bytes(b"")
    (tmp_path / "binary.txt").write_bytes(b"\xff\xfe\x00\x81" * 10)
    os.mkfifo(tmp_path / "fifo.txt")  # reading it would block forever
    paths = [a / "walk.txt", b / "walk.txt", b / "run.txt", tmp_path / "missing.txt", tmp_path / "empty.txt",
             tmp_path / "binary.txt", tmp_path / "fifo.txt"]
    res = clean_many(paths, tmp_path / "out", engine="serial", cleaner=FAST, show_progress=False)
    reasons = [(Path(r["input"]).name, r["reason"]) for r in res.records]
    assert reasons == [("walk.txt", "duplicate_output"), ("walk.txt", "duplicate_output"), ("run.txt", None),
                       ("missing.txt", "read_error"), ("empty.txt", "format_error"), ("binary.txt", "format_error"),
                       ("fifo.txt", "read_error")]
    for r in res.failed:
        assert r["reason"] in REASONS and Path(r["input"]).name in r["error"]
    dup = res.records[0]["error"]
    assert str(b / "walk.txt") in dup and "rename" in dup
    assert not (tmp_path / "out" / "walk.txt").exists()
    assert "No such file" in res.records[3]["error"] and "empty" in res.records[4]["error"]
    assert "not a regular file" in res.records[6]["error"]


def test_output_directory_must_not_be_the_input_directory(tmp_path):
    make_clips(tmp_path, ("run",))
    with pytest.raises(ValueError, match="output directory is the input directory"):
        clean_many(tmp_path, tmp_path, engine="serial", cleaner=FAST, show_progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.txt"]


def test_unwritable_output_directory(tmp_path):
    inp = tmp_path / "in"
    make_clips(inp, ("run",))
    blocker = tmp_path / "file"
    blocker.write_text("x")  # a directory cannot be made under a file (permissions do not stop root)
    with pytest.raises(OSError, match="not writable.*nothing was cleaned"):
        clean_many(inp, blocker / "out", engine="serial", cleaner=FAST, show_progress=False)
    # with the manifest elsewhere, each clip is recorded with the reason
    res = clean_many(inp, blocker / "out", engine="serial", cleaner=FAST, manifest=tmp_path / "m.jsonl",
                     show_progress=False)
    (r,) = res.records
    assert r["reason"] == "output_not_writable" and "not writable" in r["error"] and str(blocker) in r["error"]


def test_disk_full_while_writing_is_recorded_and_leaves_no_partial_file(tmp_path, monkeypatch):
    inp = tmp_path / "in"
    make_clips(inp, ("walk", "run"))
    out = tmp_path / "out"
    real_fsync = os.fsync

    def fsync(fd):  # the disk fills up while the cleaned run.txt is written
        target = Path(os.readlink(f"/proc/self/fd/{fd}"))
        if target.parent == out and target.name.startswith(".run.txt."):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    res = clean_many(inp, out, engine="serial", cleaner=FAST, show_progress=False)
    monkeypatch.setattr(os, "fsync", real_fsync)
    recs = by_input(res.records)
    assert recs["walk.txt"]["status"] == "ok"
    assert recs["run.txt"]["reason"] == "disk_full" and "No space left" in recs["run.txt"]["error"]
    assert not (out / "run.txt").exists() and not (out / "run.metrics.json").exists() and temp_files(out) == []
    # space is back: the rerun does only the failed clip once asked to
    res = clean_many(inp, out, engine="serial", cleaner=FAST, retry_failed=True, show_progress=False)
    assert [Path(p).name for p in res.ran] == ["run.txt"] and len(res.ok) == 2


def test_manifest_append_that_fails_leaves_the_manifest_intact(tmp_path, monkeypatch):
    m = Manifest(tmp_path / "m.jsonl")
    m.append({"input": "a", "status": "ok"})
    before = m.path.read_bytes()

    def fsync(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", fsync)
    with pytest.raises(OSError):
        m.append({"input": "b", "status": "ok"})
    monkeypatch.undo()
    assert m.path.read_bytes() == before
    # a partial last line (power cut) is ignored and dropped by compact
    with open(m.path, "ab") as f:
        f.write(b'{"input": "c", "sta')
    assert [r["input"] for r in m.records()] == ["a"]
    m.compact()
    assert m.path.read_bytes() == before


def _can_mount_tmpfs() -> bool:
    return os.geteuid() == 0 and sys.platform.startswith("linux")


@pytest.mark.skipif(not _can_mount_tmpfs(), reason="needs root to mount a tiny tmpfs")
def test_real_full_disk(tmp_path):
    inp = tmp_path / "in"
    make_clips(inp, ("walk", "run"))
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=48k", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("mount of a tmpfs refused here")
    try:
        res = clean_many(inp, mnt, engine="serial", cleaner=FAST, manifest=tmp_path / "m.jsonl", show_progress=False,
                         index=False)
        recs = by_input(res.records)
        assert recs["run.txt"]["status"] == "ok"  # 23 kB of 48 kB
        assert recs["walk.txt"]["reason"] == "disk_full", recs["walk.txt"]  # 36 kB more do not fit
        assert recs["walk.txt"]["error"] == f"{mnt / 'walk.txt'}: No space left on device"
        assert sorted(p.name for p in mnt.iterdir() if not p.name.startswith(".")) == ["run.metrics.json", "run.txt"]
        assert temp_files(mnt) == []
        assert len(read_records(tmp_path / "m.jsonl")) == 2
    finally:
        subprocess.run(["umount", str(mnt)], check=True)


def test_ctrl_c_leaves_no_partial_files_and_the_rerun_finishes(tmp_path):
    inp = tmp_path / "in"
    make_clips(inp, ("walk", "run"))
    n = 40  # enough clips that the run cannot end between the first manifest line and the signal
    walk = mf.load(mf.example_path("walk"))
    for k in range(n - 2):
        mf.save(corrupt(walk, seed=20 + k), inp / f"walk{k}.txt")
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "motionfix", "batch", str(inp), "-o", str(out), "--workers", "2", "--cleaner", FAST]
    # a shell starts background jobs with SIGINT ignored, and the child would inherit that: give it the default
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    manifest = out / "manifest.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None and not (manifest.exists() and read_records(manifest)):
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert b"interrupted" in err
    assert temp_files(out) == []
    done = read_records(manifest)
    assert 1 <= len(done) < n and all(r["status"] == "ok" for r in done)
    for r in done:
        mf.load(out / r["output"])  # every recorded output is whole
    res = clean_many(inp, out, engine="serial", cleaner=FAST, show_progress=False)
    assert len(res.skipped) == len(done) and len(res.ran) == n - len(done) and len(res.ok) == n


def test_cli_help_and_errors(tmp_path, capsys):
    from motionfix.app.cli import main

    with pytest.raises(SystemExit) as e:
        main(["batch", "--help"])
    assert e.value.code == 0 and "--retry-failed" in capsys.readouterr().out
    assert main(["batch", str(tmp_path / "nothing*.txt"), "-o", str(tmp_path / "o")]) == 1
    assert "matches no files" in capsys.readouterr().err
    make_clips(tmp_path / "in", ("run",))
    assert main(["batch", str(tmp_path / "in"), "-o", str(tmp_path / "o"), "--ray-address", "auto"]) == 1
    assert "--engine ray" in capsys.readouterr().err


def test_unconverged_clip_gets_a_diagnostic_report_but_no_motion(tmp_path):
    """With reports asked for, a clip whose solve stops at the iteration limit is recorded as failed, no motion or
    metrics file is written, and its report says why; the next successful run replaces that stale report."""
    from trajopt import CleanConfig

    inp = tmp_path / "in"
    make_clips(inp, ("walk",))
    out = tmp_path / "out"
    res = clean_many(inp, out, CleanConfig(max_iterations=1), engine="serial", report=True, show_progress=False,
                     time_limit=None)
    (r,) = res.records
    assert r["status"] == "failed" and r["reason"] == "unconverged"
    assert r["clean_status"] in ("iteration_limit", "infeasible")
    assert r["files"] == {"report": "walk.report.html"} and "report says why" in r["error"]
    assert not (out / "walk.txt").exists() and not (out / "walk.metrics.json").exists()
    page = (out / "walk.report.html").read_text()
    assert r["clean_status"] in page
    assert "href='walk.report.html'" in (out / "index.html").read_text()
    # converged now: the motion, metrics and a fresh report replace the diagnostic one
    res = clean_many(inp, out, engine="serial", report=True, show_progress=False, retry_failed=True)
    (r,) = res.records
    assert r["status"] == "ok" and (out / "walk.txt").exists()
    assert (out / "walk.report.html").read_text() != page


def test_script_without_main_guard_gets_a_clear_error_not_an_endless_respawn(tmp_path):
    """Spawned workers import the main module: a script that calls clean_many at top level makes every worker die
    while starting. The run stops after a few such pools with an error that says what to do."""
    make_clips(tmp_path / "in", ("walk",))
    script = tmp_path / "unguarded.py"
    script.write_text("from motionfix.app.batch import clean_many\n"
                      f"clean_many({str(tmp_path / 'in')!r}, {str(tmp_path / 'out')!r}, engine='local', workers=2, "
                      f"show_progress=False, cleaner={FAST!r})\n")
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "WorkerStartError" in proc.stderr and "__main__" in proc.stderr


def test_config_digest_follows_the_contents_of_files_the_config_names(tmp_path):
    """Editing a contact-override file (same name) makes earlier outputs out of date; so does creating it."""
    from trajopt import CleanConfig

    from motionfix.app.batch.tasks import config_digest

    f = tmp_path / "contacts.json"
    cfg = CleanConfig(contacts_file=str(f))
    missing = config_digest(cfg)
    f.write_text('{"left_heel": {"add": [[0, 5]]}}')
    first = config_digest(cfg)
    assert first != missing and config_digest(cfg) == first
    f.write_text('{"left_heel": {"add": [[0, 6]]}}')
    assert config_digest(cfg) != first
    assert config_digest(CleanConfig()) != first


def test_cli_batch_with_reports(tmp_path, capsys):
    from motionfix.app.cli import main

    from trajopt import CleanConfig

    from motionfix.app.batch.tasks import config_digest

    make_clips(tmp_path / "in", ("run",))
    (tmp_path / "in" / "junk.txt").write_text("[]")
    cfg = tmp_path / "clean.toml"
    cfg.write_text("accel_sigma = 4.5\n")
    assert main(["batch", str(tmp_path / "in" / "*.txt"), "-o", str(tmp_path / "o"), "--engine", "serial",
                 "--report", "--strict", "--config", str(cfg)]) == 1
    text = capsys.readouterr().out
    assert "ok 1, failed 1" in text and "junk.txt" in text
    (rec,) = [r for r in read_records(tmp_path / "o" / "manifest.jsonl") if r["status"] == "ok"]
    assert rec["config_sha256"] == config_digest(CleanConfig(accel_sigma=4.5), "trajopt:clean", report=True)
    assert rec["config_sha256"] != config_digest(CleanConfig(), "trajopt:clean", report=True)
    cfg.write_text("accel_sigm = 4.5\n")  # a typo is an error naming the option, before anything runs
    assert main(["batch", str(tmp_path / "in"), "-o", str(tmp_path / "o2"), "--config", str(cfg)]) == 1
    assert "accel_sigm" in capsys.readouterr().err and not (tmp_path / "o2").exists()
    page = (tmp_path / "o" / "index.html").read_text()
    assert "href='run.report.html'" in page
    assert (tmp_path / "o" / "run.report.html").read_text().lstrip().lower().startswith("<!doctype html")
