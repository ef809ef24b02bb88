"""Hostile inputs: tiny files that declare huge sizes, decompression bombs, gap fills, recursion, code-running
pickles and npz object arrays, absurd values, inconsistent headers.

Every file is read by ``motionfix info FILE`` in a child process under a 4 GiB address-space limit
(``RLIMIT_AS``): each must end within 30 s below 2 GB resident, either with exit 1 and one line on stderr that
names the file, or by loading. One child imports motionfix once and forks a grandchild per file (its own limits,
its own ``wait4`` resource usage), so that the whole set costs a few seconds.
"""
from __future__ import annotations

import bz2
import gzip
import io
import json
import lzma
import os
import pickle
import struct
import subprocess
import sys
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest

import motionfix as mf
from data_formats import deepmimic, vibe
from motionfix.errors import FormatError
from motionfix.limits import LimitError, Limits

ROOT = Path(__file__).resolve().parent.parent
AS_LIMIT = 4 << 30
MAX_SECONDS = 30.0
MAX_RSS = 2 << 30

#: Runs in the child: reads JSON [[name, path], ...] from argv, prints one JSON line per file.
CHILD = r"""
import json, os, resource, sys, time
from motionfix.app.cli import main
cases = json.loads(sys.argv[1])
out_dir = sys.argv[2]
for name, path in cases:
    err = os.path.join(out_dir, name + ".stderr")
    t0 = time.monotonic()
    pid = os.fork()
    if pid == 0:
        try:
            resource.setrlimit(resource.RLIMIT_AS, (%(as_limit)d, %(as_limit)d))
            resource.setrlimit(resource.RLIMIT_CPU, (%(cpu)d, %(cpu)d + 5))
            fd = os.open(err, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
            os.dup2(fd, 2)
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            code = main(["info", path])
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
        except BaseException as e:
            import traceback
            traceback.print_exc()
            code = 99
        sys.stderr.flush()
        os._exit(code)
    _, status, usage = os.wait4(pid, 0)
    rc = os.waitstatus_to_exitcode(status)
    print(json.dumps({"name": name, "path": path, "rc": rc, "seconds": time.monotonic() - t0,
                      "rss": usage.ru_maxrss * 1024, "stderr": open(err).read()}), flush=True)
"""


# ---- building the files --------------------------------------------------------------------------------------------

class _Call:
    """Pickles as ``fn(*args)`` without running it: how a hostile pickle names a call."""

    def __init__(self, fn, *args):
        self.fn, self.args = fn, args

    def __reduce__(self):
        return self.fn, self.args


def _vibe_track(n: int = 2) -> dict:
    return vibe.synthesize(mf.load("example:walk").slice(0, n), [1.0, 1.2, 5.0])


def _walk_doc() -> dict:
    return json.loads(deepmimic.dumps(mf.load("example:walk")))


def _bvh_text(frames_decl: int, rows: int) -> str:
    text = mf.io.example_path("walk")
    from data_formats import bvh

    full = bvh.dumps(mf.load(text))
    head, motion = full.split("MOTION\n")
    lines = motion.splitlines()
    data = lines[2:]
    data = (data * (rows // len(data) + 1))[:rows]
    return head + "MOTION\n" + f"Frames: {frames_decl}\n" + lines[1] + "\n" + "\n".join(data) + "\n"


def _deep_bvh(n_joints: int) -> str:
    lines = ["HIERARCHY", "ROOT Hips", "{", "OFFSET 0 0 0", "CHANNELS 6 Xposition Yposition Zposition Zrotation "
             "Yrotation Xrotation"]
    for i in range(n_joints):
        lines += [f"JOINT j{i}", "{", "OFFSET 0 1 0", "CHANNELS 3 Zrotation Yrotation Xrotation"]
    lines += ["End Site", "{", "OFFSET 0 1 0", "}"] + ["}"] * (n_joints + 1)
    width = 6 + 3 * n_joints
    lines += ["MOTION", "Frames: 1", "Frame Time: 0.033333", " ".join(["0"] * width)]
    return "\n".join(lines) + "\n"


def _npy_bytes(header_shape, dtype="<f8", data: bytes = b"") -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": False, "shape": tuple(header_shape)})
    return buf.getvalue() + data


def _npz(path: Path, members: dict[str, bytes], compress: bool = True) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED) as z:
        for name, data in members.items():
            z.writestr(name + ".npy", data)
    return path


def _arr(a) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(a), allow_pickle=True)
    return buf.getvalue()


def _zero_bomb(kind: str, chunks: int, chunk: int = 8 << 20) -> bytes:
    """A pickle ``{"poses": [b"\\0" * chunk, ...]}`` of ``chunks`` chunks, compressed by repeating one compressed
    chunk (gzip/bz2/xz members concatenate; zlib after a full flush): the file is tiny, the stream gigabytes."""
    head = b"\x80\x04}\x8c\x05poses]"
    body = b"\x8e" + struct.pack("<Q", chunk) + bytes(chunk) + b"a"
    tail = b"s."
    if kind == "zlib":
        c = zlib.compressobj(9)
        h = c.compress(head) + c.flush(zlib.Z_FULL_FLUSH)
        b = c.compress(body) + c.flush(zlib.Z_FULL_FLUSH)
        return h + b * chunks + c.compress(tail) + c.flush()
    comp = {"gzip": lambda d: gzip.compress(d, 6), "bz2": lambda d: bz2.compress(d, 9),
            "xz": lambda d: lzma.compress(d, preset=0)}[kind]
    return comp(head) + comp(body) * chunks + comp(tail)


def _declared_bomb(kind: str) -> bytes:
    """A pickle whose BINBYTES8 declares 6 GB (followed by a little data), compressed."""
    raw = b"\x80\x04}\x8c\x05poses\x8e" + struct.pack("<Q", 6_000_000_000) + bytes(1 << 20)
    return {"gzip": gzip.compress, "bz2": bz2.compress, "zlib": zlib.compress, "xz": lzma.compress}[kind](raw)


def build_cases(d: Path) -> dict[str, tuple[Path, str]]:
    """name -> (file, expected outcome: ``"error"`` or ``"load"``)."""
    cases: dict[str, tuple[Path, str]] = {}

    def add(name, filename, data, expect="error"):
        p = d / filename
        if isinstance(data, str):
            p.write_text(data)
        else:
            p.write_bytes(data)
        cases[name] = (p, expect)

    track = _vibe_track(2)
    # ---- huge declared sizes
    t = dict(track, frame_ids=np.array([0, 99_999]))  # 99,998 frames to fill: at the limit, loads
    add("vibe_gap_at_limit", "gap_at_limit.pkl", pickle.dumps({1: t}), "load")
    t = dict(track, frame_ids=np.array([0, 100_002]))
    add("vibe_gap_over_limit", "gap_over_limit.pkl", pickle.dumps({1: t}))
    doc = _walk_doc()
    for fr in doc["Frames"][:-1]:
        fr[0] = 1e-4
    doc["Frames"][5][0] = doc["Frames"][6][0] = 10.0  # resampled to 0.1 ms: 200,000 frames
    add("deepmimic_resample_over_limit", "resample.txt", json.dumps(doc))
    for name, ids in (("vibe_gap_1e7", [0, 10**7]), ("vibe_gap_1e12", [0, 10**12]), ("vibe_ids_1e30", [0, 10**30])):
        t = dict(track, frame_ids=np.array(ids, dtype=object if ids[1] > 2**62 else np.int64))
        add(name, f"{name}.pkl", pickle.dumps({1: t}))
    for name, dur in (("deepmimic_dur_1e6", 1e6), ("deepmimic_dur_1e4", 1e4), ("deepmimic_dur_1e-300", 1e-300)):
        doc = _walk_doc()
        doc["Frames"][3][0] = dur
        add(name, f"{name}.txt", json.dumps(doc))
    add("bvh_frames_1e12", "frames.bvh", _bvh_text(10**12, 3))
    add("npy_declared_1e9", "declared.npy", _npy_bytes((10**9, 17, 3), data=bytes(4096)))
    # ---- pickles: size, bombs, code
    add("pickle_bytearray_6e9", "bytearray.pkl", pickle.dumps({"poses": _Call(bytearray, 6_000_000_000)}, 2))
    add("pickle_bytearray8_6e9", "bytearray8.pkl", b"\x80\x05}\x8c\x05poses\x96" + struct.pack("<Q", 6 * 10**9)
        + b"s.")
    add("pickle_set_range", "setrange.pkl", pickle.dumps({"poses": _Call(set, range(10**10))}, 4))
    add("pickle_ndarray_call", "ndarray.pkl", pickle.dumps({"poses": _Call(np.ndarray, (10**6, 10**6))}, 2))
    for kind in ("gzip", "bz2", "zlib", "xz"):
        add(f"bomb_{kind}_stream", f"bomb_{kind}.pkl", _zero_bomb(kind, 200))  # 1.7 GB of zeros
        add(f"bomb_{kind}_declared", f"declared_{kind}.pkl", _declared_bomb(kind))
    marker = d / "pwned"
    add("pickle_os_system", "system.pkl", pickle.dumps({"poses": _Call(os.system, f"touch {marker}")}, 2))
    add("pickle_eval", "eval.pkl", pickle.dumps({"poses": _Call(eval, f"open({str(marker)!r}, 'w')")}, 4))
    # found by the fuzzer: a dtype state cut short by a flipped byte made numpy's ndarray.__setstate__ segfault
    add("pickle_malformed_dtype_state", "dtype_state.pkl",
        b'\x80\x04\x95\x9b\x00\x00\x00\x00\x00\x00\x00}\x94\x8c\nsmpl_poses\x94\x8c\x16numpy._core.multiarray\x94'
        b'\x8c\x0c_reconstruct\x94\x93\x94\x8c\x05numpy\x94\x8c\x07ndarray\x94\x93\x94K\x00\x85\x94C\x01b\x94\x87\x94R'
        b'\x94(K!K\x02\x85\x94h\x05\x8c\x05dtype\x94\x93\x94\x8c\x02U1\x94\x89\x88\x87\x94R\x94(K\x03\x8c\x01<rD\x94'
        b'NNNK\x04K\x04K\x08t\x94b\x89C\x08a\x00\x00\x00b\x00\x00\x00\x94t\x94bs.')
    add("pickle_deep", "deep.pkl", b"\x80\x04}\x8c\x05poses" + b"]" * 100_000 + b"a" * 99_999 + b"s.")
    add("pickle_cycle", "cycle.pkl", b"\x80\x04}\x8c\x05poses]q\x01h\x01as.")  # poses = a list inside itself
    # ---- npz: unused bomb member, declared sizes, object arrays
    walk = mf.load("example:walk")
    from data_formats import smpl

    poses, trans = smpl.from_humanoid(walk, world="z-up")
    good = {"poses": _arr(poses), "trans": _arr(trans), "mocap_framerate": _arr(30.0)}
    huge_unused = _npy_bytes((750_000_000,), data=bytes(1 << 16))  # declares 6 GB, holds 64 KB: never read
    add("npz_unused_huge_member", "unused.npz", b"", "load")
    _npz(cases["npz_unused_huge_member"][0], dict(good, dmpls=huge_unused))
    add("npz_declared_poses", "declared.npz", b"")
    _npz(cases["npz_declared_poses"][0], dict(good, poses=_npy_bytes((10**9, 72), data=bytes(1 << 16))))
    add("npz_object_poses", "object.npz", b"")
    _npz(cases["npz_object_poses"][0], dict(good, poses=_arr(np.array([_Call(os.system, f"touch {marker}")],
                                                                           dtype=object))))
    add("npz_many_members", "many.npz", b"")
    _npz(cases["npz_many_members"][0], dict(good, **{f"m{i}": _arr(0.0) for i in range(2000)}), compress=False)
    add("npz_empty_framerate", "emptyfps.npz", b"")
    _npz(cases["npz_empty_framerate"][0], dict(good, mocap_framerate=_arr(np.zeros(0))))
    add("npz_pose_1e308", "bigpose.npz", b"")
    _npz(cases["npz_pose_1e308"][0], dict(good, poses=_arr(np.full_like(poses, 1.7e308))))
    add("npz_trans_1e200", "bigtrans.npz", b"")
    _npz(cases["npz_trans_1e200"][0], dict(good, trans=_arr(np.full_like(trans, 1e200))))
    add("smpl_pickle_empty_fps", "emptyfps.pkl", pickle.dumps({"smpl_poses": poses, "fps": np.zeros(0)}))
    add("smpl_pickle_nested_list", "nested.pkl", pickle.dumps({"smpl_poses": _shared_nest(40)}))
    add("smpl_pickle_range", "range.pkl", pickle.dumps({"smpl_poses": [range(10**9)] * 72}, 4))  # numpy: 576 GB
    # ---- recursion
    add("deepmimic_deep_json", "deep.txt", '{"Loop": "wrap", "Frames": ' + "[" * 200_000 + "]" * 200_000 + "}")
    add("bvh_5000_joints", "joints5000.bvh", _deep_bvh(5000))
    # ---- overflow, absurd values
    doc = _walk_doc()
    doc["Frames"][2][5] = "BIGINT"
    text = json.dumps(doc).replace('"BIGINT"', "1" + "0" * 400)
    add("deepmimic_int_400_digits", "bigint.txt", text)
    doc = _walk_doc()
    doc["Frames"][1][1] = 1e200
    add("deepmimic_root_1e200", "root1e200.txt", json.dumps(doc))
    t = dict(track, orig_cam=track["orig_cam"] * np.array([1e-10, 1e-10, 1.0, 1.0]))
    add("vibe_root_8e9", "farroot.pkl", pickle.dumps({1: t}))
    t = dict(track, pose=np.full_like(track["pose"], 1.7e308))
    add("vibe_pose_1e308", "bigpose.pkl", pickle.dumps({1: t}))
    # ---- inconsistent headers
    add("bvh_frames_5_rows_39", "rows.bvh", _bvh_text(5, 39))
    doc = _walk_doc()
    doc["Loop"] = 1
    add("deepmimic_loop_int", "loop.txt", json.dumps(doc))
    return cases


def _shared_nest(depth: int):
    """A list nested ``depth`` deep whose every level holds its child twice: 2**depth numbers for np.asarray,
    a few hundred bytes pickled (the memo shares them)."""
    v = [0.0]
    for _ in range(depth):
        v = [v, v]
    return v


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory):
    d = tmp_path_factory.mktemp("hostile")
    cases = build_cases(d)
    script = CHILD % {"as_limit": AS_LIMIT, "cpu": int(MAX_SECONDS)}
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               OMP_NUM_THREADS="1")
    env.pop("MOTIONFIX_LIMITS", None)  # the defaults
    r = subprocess.run([sys.executable, "-c", script, json.dumps([[k, str(p)] for k, (p, _) in cases.items()]),
                        str(d)], capture_output=True, text=True, env=env, cwd=str(ROOT), timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    got = {o["name"]: o for o in map(json.loads, r.stdout.splitlines())}
    for o in got.values():
        print(f"{o['name']:28s} rc {o['rc']} {o['seconds']:6.2f} s {o['rss'] / 2**20:7.0f} MB  {o['stderr'][:150]!r}")
    assert set(got) == set(cases)
    return {k: (got[k], cases[k][1], d) for k in cases}


CASE_NAMES = [
    "vibe_gap_at_limit", "vibe_gap_over_limit", "deepmimic_resample_over_limit", "vibe_gap_1e7", "vibe_gap_1e12",
    "vibe_ids_1e30", "deepmimic_dur_1e6", "deepmimic_dur_1e4",
    "deepmimic_dur_1e-300", "bvh_frames_1e12", "npy_declared_1e9", "pickle_bytearray_6e9", "pickle_bytearray8_6e9",
    "pickle_set_range", "pickle_ndarray_call", *(f"bomb_{k}_{v}" for k in ("gzip", "bz2", "zlib", "xz")
                                                 for v in ("stream", "declared")),
    "pickle_os_system", "pickle_eval", "pickle_malformed_dtype_state", "pickle_deep", "pickle_cycle",
    "npz_unused_huge_member",
    "npz_declared_poses", "npz_object_poses", "npz_many_members", "npz_empty_framerate", "npz_pose_1e308",
    "npz_trans_1e200", "smpl_pickle_empty_fps", "smpl_pickle_nested_list", "smpl_pickle_range",
    "deepmimic_deep_json", "bvh_5000_joints",
    "deepmimic_int_400_digits", "deepmimic_root_1e200", "vibe_root_8e9", "vibe_pose_1e308", "bvh_frames_5_rows_39",
    "deepmimic_loop_int",
]


@pytest.mark.parametrize("name", CASE_NAMES)
def test_hostile_file_ends_within_bounds(outcomes, name):
    o, expect, d = outcomes[name]
    assert o["seconds"] < MAX_SECONDS, o
    assert o["rss"] < MAX_RSS, o
    lines = o["stderr"].strip().splitlines()
    if expect == "load":
        assert o["rc"] == 0, o["stderr"]
        assert not lines, o["stderr"]
    else:
        assert o["rc"] == 1, o["stderr"][-3000:]
        assert len(lines) == 1, o["stderr"][-3000:]
        assert o["path"] in lines[0] and "error" in lines[0], lines[0]
    assert not (d / "pwned").exists()  # no pickle ran code


def test_bounds_named_in_the_messages(outcomes):
    """The limit breaches say which limit and how to raise it; the unsafe pickles say what they referenced."""
    msg = {k: o["stderr"] for k, (o, _, _) in outcomes.items()}
    assert "max_frames" in msg["vibe_gap_1e7"] and "frame_ids" in msg["vibe_gap_1e7"]
    assert "max_created_frames" in msg["vibe_gap_over_limit"]
    assert "max_created_frames" in msg["deepmimic_resample_over_limit"]
    assert "max_object_bytes" in msg["pickle_set_range"]
    assert "max_frame_duration_s" in msg["deepmimic_dur_1e6"]
    assert "min_frame_duration_s" in msg["deepmimic_dur_1e-300"]
    assert "max_object_bytes" in msg["pickle_bytearray_6e9"]
    assert "max_compression_ratio" in msg["bomb_bz2_stream"]
    assert "posix.system" in msg["pickle_os_system"] or "os.system" in msg["pickle_os_system"]
    assert "max_depth" in msg["deepmimic_deep_json"] and "max_depth" in msg["pickle_deep"]
    assert "max_joints" in msg["bvh_5000_joints"]
    assert "max_elements" in msg["smpl_pickle_nested_list"] and "max_elements" in msg["smpl_pickle_range"]
    assert "max_angle_rad" in msg["npz_pose_1e308"] and "max_position_m" in msg["deepmimic_root_1e200"]
    assert "max_position_m" in msg["vibe_root_8e9"]
    assert "39" in msg["bvh_frames_5_rows_39"] and "Frames" in msg["bvh_frames_5_rows_39"]
    assert "Loop" in msg["deepmimic_loop_int"]


# ---- limits can be raised, in-process (small sizes) ----------------------------------------------------------------

def test_limits_are_overridable(tmp_path):
    doc = _walk_doc()
    p = tmp_path / "long.txt"
    p.write_text(json.dumps(doc))
    with pytest.raises(LimitError, match=r"max_frames=10\b.*Limits\(max_frames="):
        mf.load(p, limits=Limits(max_frames=10))
    assert mf.load(p).n_frames == len(doc["Frames"])
    with mf.limits.using(max_frames=10):
        with pytest.raises(LimitError) as e:
            mf.load(p)
    assert e.value.limit == "max_frames" and str(p) in str(e.value) and e.value.field == "Frames"
    assert mf.load(p).n_frames == len(doc["Frames"])  # the block's setting is gone
    doc["Frames"][3][0] = 20.0
    p.write_text(json.dumps(doc))
    with pytest.raises(FormatError, match="max_frame_duration_s"):
        mf.load(p)
    m = mf.load(p, limits=Limits(max_frame_duration_s=60))  # resampled to the median rate: about 600 frames more
    assert m.n_frames > 600
    with pytest.raises(LimitError, match="max_created_frames"):
        mf.load(p, limits=Limits(max_frame_duration_s=60, max_created_frames=100))
    with pytest.raises(ValueError, match="positive"):
        Limits(max_frames=0)
    with pytest.raises(TypeError, match="unknown limit"):
        Limits().replace(max_framez=3)


def test_limits_from_the_environment(tmp_path, monkeypatch):
    """``MOTIONFIX_LIMITS`` raises a limit for the command line (and any program); a bad value is one error."""
    from motionfix import limits

    assert limits.parse("max_frames=2e6, max_decompressed_bytes=4GiB").max_decompressed_bytes == 4 << 30
    assert limits.parse("max_position_m=1e6").max_position_m == 1e6
    for bad in ("max_framez=3", "max_frames", "max_frames=abc", "max_frames=0"):
        with pytest.raises(ValueError):
            limits.parse(bad)
    p = mf.io.example_path("walk")
    monkeypatch.setenv("MOTIONFIX_LIMITS", "max_frames=10")
    with pytest.raises(LimitError, match="MOTIONFIX_LIMITS=max_frames="):
        mf.load(p)
    assert mf.load(p, limits=Limits()).n_frames == 39  # an explicit Limits wins
    monkeypatch.setenv("MOTIONFIX_LIMITS", "max_frames=ten")
    with pytest.raises(ValueError, match="MOTIONFIX_LIMITS"):
        mf.load(p)
    monkeypatch.delenv("MOTIONFIX_LIMITS")
    assert mf.load(p).n_frames == 39


def test_limit_flags_for_the_commands():
    """The helper the commands will call for ``--limit NAME=VALUE`` (wired in after the CLI's move)."""
    import argparse

    from motionfix import limits

    p = argparse.ArgumentParser()
    limits.add_argument(p)
    args = p.parse_args(["--limit", "max_frames=2e6", "--limit", "max_decompressed_bytes=4GiB"])
    lim = limits.from_arguments(args.limit)
    assert lim.max_frames == 2_000_000 and lim.max_decompressed_bytes == 4 << 30
    assert limits.from_arguments([]) == limits.current()
    with pytest.raises(ValueError, match="max_framez"):
        limits.from_arguments(["max_framez=1"])


def test_decompressed_byte_limit(tmp_path):
    from data_formats import safe_pickle

    data = gzip.compress(pickle.dumps({"poses": np.random.default_rng(0).normal(size=(300, 72))}))
    assert safe_pickle.loads(data)["poses"].shape == (300, 72)
    with mf.limits.using(max_decompressed_bytes=100_000):
        with pytest.raises(LimitError, match="max_decompressed_bytes"):
            safe_pickle.loads(data, "x.pkl")


def test_stray_failure_becomes_a_format_error_with_its_cause(tmp_path, monkeypatch):
    """The last safety net in motionfix.load: a content failure a reader missed names the file and keeps the
    original exception; a bug (TypeError) passes unchanged."""
    p = tmp_path / "walk.txt"
    p.write_text(deepmimic.dumps(mf.load("example:walk")))

    def overflow(*a, **k):
        raise OverflowError("math range error")

    monkeypatch.setattr(deepmimic, "load", overflow)
    with pytest.raises(FormatError, match="walk.txt.*OverflowError") as e:
        mf.load(p)
    assert isinstance(e.value.__cause__, OverflowError)

    def bug(*a, **k):
        raise TypeError("a bug")

    monkeypatch.setattr(deepmimic, "load", bug)
    with pytest.raises(TypeError, match="a bug"):
        mf.load(p)


# ---- output paths, checked before any solve -----------------------------------------------------------------------

def test_check_output_path(tmp_path, monkeypatch):
    from motionfix.fileio import check_output_dir, check_output_path

    src = tmp_path / "in.txt"
    src.write_text("x")
    assert check_output_path(tmp_path / "out.txt", [src]) == tmp_path / "out.txt"
    assert not list(tmp_path.glob(".motionfix-probe*"))  # the probe leaves nothing
    with pytest.raises(ValueError, match="overwrite the input"):
        check_output_path(src, [src])
    with pytest.raises(ValueError, match="overwrite the input"):
        check_output_path(tmp_path / "." / "in.txt", [src])
    with pytest.raises(FileNotFoundError, match="does not exist"):
        check_output_path(tmp_path / "missing" / "out.txt")
    with pytest.raises(ValueError, match="directory"):
        check_output_path(tmp_path)
    with pytest.raises(NotADirectoryError):
        check_output_path(src / "out.txt")
    with pytest.raises(PermissionError, match="cannot write"):
        check_output_path("/sys/out.txt")  # not writable, even by root
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, 0o555)
    try:
        if os.geteuid() != 0:  # root writes anyway; the probe tells the truth either way
            with pytest.raises(PermissionError, match="cannot write"):
                check_output_path(ro / "out.txt")
        import tempfile

        def refuse(*a, **k):
            raise PermissionError(13, "Permission denied")

        monkeypatch.setattr(tempfile, "mkstemp", refuse)
        with pytest.raises(PermissionError, match=f"{ro}.*cannot write"):
            check_output_path(ro / "out.txt")
        with pytest.raises(PermissionError):
            check_output_dir(ro)
    finally:
        os.chmod(ro, 0o755)
    monkeypatch.undo()
    assert check_output_dir(tmp_path / "new" / "dir", create=True).is_dir()
    with pytest.raises(FileNotFoundError):
        check_output_dir(tmp_path / "absent")
    with pytest.raises(NotADirectoryError):
        check_output_dir(src)


def test_clean_to_an_unwritable_folder_fails_before_the_solve(tmp_path, monkeypatch, capsys):
    """``motionfix clean`` checks its output paths first (through check_output_path's probe): no solve runs."""
    import tempfile

    import trajopt
    from motionfix.app.cli import main

    def no_solve(*a, **k):
        raise AssertionError("the solve ran before the output folder was checked")

    monkeypatch.setattr(trajopt, "clean", no_solve)
    assert main(["clean", "example:walk", "-o", "/sys/walk_clean.txt"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "/sys: cannot write" in err[0]
    ro = tmp_path / "ro"
    ro.mkdir()
    real = tempfile.mkstemp

    def refuse(*a, dir=None, **k):
        if dir is not None and Path(dir) == ro:
            raise PermissionError(13, "Permission denied")
        return real(*a, dir=dir, **k)

    monkeypatch.setattr(tempfile, "mkstemp", refuse)  # a read-only folder, also for root
    assert main(["clean", "example:walk", "-o", str(ro / "walk_clean.txt")]) == 1
    assert f"{ro}: cannot write" in capsys.readouterr().err


def test_batch_records_hostile_files_as_format_errors(tmp_path):
    """Files that used to escape as IndexError / OverflowError / RecursionError / LinAlgError (recorded as ``error``)
    are ``format_error`` records naming the file."""
    from motionfix.app.batch import clean_many

    walk = mf.load("example:walk")
    from data_formats import smpl

    poses, trans = smpl.from_humanoid(walk, world="z-up")
    good = {"poses": _arr(poses), "trans": _arr(trans), "mocap_framerate": _arr(30.0)}
    _npz(tmp_path / "emptyfps.npz", dict(good, mocap_framerate=_arr(np.zeros(0))))
    _npz(tmp_path / "bigpose.npz", dict(good, poses=_arr(np.full_like(poses, 1.7e308))))
    doc = _walk_doc()
    doc["Frames"][2][5] = "BIGINT"
    (tmp_path / "bigint.txt").write_text(json.dumps(doc).replace('"BIGINT"', "1" + "0" * 400))
    (tmp_path / "deep.txt").write_text('{"Frames": ' + "[" * 100_000 + "]" * 100_000 + "}")
    (tmp_path / "joints.bvh").write_text(_deep_bvh(5000))
    doc = _walk_doc()
    doc["Frames"][3][0] = 1e-300
    (tmp_path / "tiny_dt.txt").write_text(json.dumps(doc))
    paths = sorted(p for p in tmp_path.iterdir() if p.is_file())
    res = clean_many(paths, tmp_path / "out", engine="serial", show_progress=False, index=False)
    for r in res.records:
        assert r["reason"] == "format_error", r
        assert Path(r["input"]).name in r["error"]


def test_bvh_without_leg_length_is_a_format_error(tmp_path):
    """All offsets zero: no unit to detect, nothing to scale by (was a ZeroDivisionError with units given)."""
    import re

    text = (ROOT / "tests" / "data" / "cmu_walk" / "02_01_first180.bvh").read_text()
    head, motion = text.split("MOTION", 1)
    p = tmp_path / "zero_legs.bvh"
    p.write_text(re.sub(r"OFFSET\s+\S+\s+\S+\s+\S+", "OFFSET 0 0 0", head) + "MOTION" + motion)
    with pytest.raises(FormatError, match="cannot detect the length unit"):
        mf.load(p)
    with pytest.raises(FormatError, match="legs .* 0 m long"):
        mf.load(p, units="cm")
