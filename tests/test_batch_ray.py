"""motionfix batch on Ray: same bytes as the local engine, lost workers rerun, hung clips cancelled.

Skipped only where ray is not installed (``pip install 'motionfix[ray]'``).
"""
from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import pytest

import motionfix as mf
from motionfix.app.batch import clean_many, read_records
from motionfix.noise import corrupt

ray = pytest.importorskip("ray")


def make_clips(d: Path, specs) -> None:
    d.mkdir(parents=True, exist_ok=True)
    for name, clip, seed in specs:
        mf.save(corrupt(mf.load(mf.example_path(clip)), seed=seed), d / f"{name}.txt")


def test_ray_local_cluster_gives_the_same_bytes_as_the_local_engines(tmp_path):
    inp = tmp_path / "in"
    make_clips(inp, [("run", "run", 0), ("run1", "run", 1), ("walk", "walk", 2)])
    (inp / "bad.txt").write_text("{")
    # the serial engine writes the same bytes as the process pool (tests/test_batch.py): the cheaper reference here
    local = clean_many(inp, tmp_path / "local", engine="serial", show_progress=False)
    on_ray = clean_many(inp, tmp_path / "ray", engine="ray", workers=2, show_progress=False)
    assert not ray.is_initialized()  # the cluster started for the run was shut down
    assert on_ray.engine == "ray" and on_ray.workers == 2
    assert [r["status"] for r in on_ray.records] == [r["status"] for r in local.records]
    assert sum(r["status"] == "ok" for r in on_ray.records) >= 2
    for a, b in zip(local.records, on_ray.records):
        assert a["reason"] == b["reason"] and a["outputs_sha256"] == b["outputs_sha256"]
        for name in a["files"].values():
            assert (tmp_path / "local" / name).read_bytes() == (tmp_path / "ray" / name).read_bytes(), name
    assert {r["engine"] for r in read_records(on_ray.manifest)} == {"ray"}


def _ray_task_pids() -> list[int]:
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes()
            except OSError:
                continue
            if cmd.startswith(b"ray::_ray_task"):
                pids.append(int(d.name))
    return pids


@pytest.mark.slow
def test_ray_killed_worker_is_rerun_and_hung_clip_cancelled(tmp_path):
    from motionfix.resample import resample

    inp = tmp_path / "in"
    make_clips(inp, [(f"walk{k}", "walk", k) for k in (1, 2, 4, 5)] + [("run", "run", 0)])
    # about 18000 frames: some 50 s of real optimisation (kinematic + dynamics at ~350 frames/s), far past the limit
    mf.save(resample(corrupt(mf.load(mf.example_path("getup_faceup")), seed=3), 4800.0), inp / "long.txt")
    out = tmp_path / "out"
    box = {}

    def go():
        box["result"] = clean_many(inp, out, engine="ray", workers=2, time_limit=25.0, show_progress=False)

    th = threading.Thread(target=go)
    th.start()
    killed = None
    deadline = time.time() + 120
    manifest = out / "manifest.jsonl"
    while time.time() < deadline and th.is_alive() and killed is None:
        if manifest.exists() and read_records(manifest):
            pids = [p for p in _ray_task_pids()]
            if pids:
                killed = pids[-1]
                os.kill(killed, signal.SIGKILL)
        time.sleep(0.05)
    th.join(300)
    assert killed is not None and not th.is_alive()
    res = box["result"]
    names = sorted(Path(r["input"]).name for r in read_records(manifest))
    assert names == sorted(p.name for p in inp.iterdir())  # each clip exactly once
    recs = {Path(r["input"]).name: r for r in res.records}
    assert recs["long.txt"]["reason"] == "timeout"
    assert not [r for n, r in recs.items() if n != "long.txt" and r["reason"] in ("worker_lost", "timeout", "error")]


@pytest.mark.slow
def test_ray_cluster_by_address(tmp_path):
    """A cluster started outside the run (``ray start --head``) is used by address and left running."""
    import socket
    import subprocess
    import sys

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ray_cli = Path(sys.executable).with_name("ray")
    head = subprocess.Popen([str(ray_cli), "start", "--head", "--block", f"--port={port}", "--num-cpus=2",
                             "--include-dashboard=false", "--disable-usage-stats"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        inp = tmp_path / "in"
        make_clips(inp, [("run", "run", 0), ("walk", "walk", 1)])
        res = None
        for _ in range(60):  # wait for the head to accept drivers
            try:
                res = clean_many(inp, tmp_path / "out", engine="ray", ray_address=f"127.0.0.1:{port}",
                                 show_progress=False)
                break
            except ConnectionError:
                time.sleep(1)
        assert res is not None and res.workers == 2  # the cluster's CPUs
        assert [r["reason"] for r in res.records if r["status"] != "ok"] in ([], ["unconverged"])
        assert head.poll() is None  # the cluster is still up
    finally:
        os.killpg(head.pid, signal.SIGTERM)
        head.wait(60)
        current = Path("/tmp/ray/ray_current_cluster")  # `ray start` leaves its address here for ray.init()
        if current.is_file() and current.read_text().strip().endswith(f":{port}"):
            current.unlink()
