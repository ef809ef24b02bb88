"""Seeded, bounded fuzzing of every reader through ``motionfix.load``.

Each format starts from a valid file built from a shipped clip and is mutated structure-aware (JSON values and
frames, BVH header lines, tokens and channels, pickled and ``.npz`` fields replaced by hostile objects of every
kind, frame ids, compression) and byte-wise (flips, insertions, deletions, duplications, truncation). Every
outcome must be a loaded motion without NaN, or a motionfix error (:class:`~motionfix.errors.MotionfixError`:
FormatError, UnsafePickleError, LimitError), within a time and memory bound. The default run takes a few hundred
mutants per format; ``-m slow`` runs five times as many with other seeds.
"""
from __future__ import annotations

import bz2
import gzip
import json
import lzma
import os
import pickle
import subprocess
import sys
import time
import traceback
import zlib
from pathlib import Path

import numpy as np
import pytest

import motionfix as mf
from data_formats import bvh, deepmimic, smpl, videopose3d, vibe
from motionfix.errors import MotionfixError

#: Limits for the fuzz run: small, so that a mutant that asks for a large gap fill or resample costs little.
FUZZ_LIMITS = dict(max_frames=20_000, max_created_frames=2_000, max_decompressed_bytes=64 << 20,
                   max_object_bytes=64 << 20, max_member_bytes=64 << 20, max_elements=5_000_000)
MAX_SECONDS_PER_MUTANT = 10.0
AS_LIMIT = 4 << 30  # the child's address space
MAX_RSS = 2 << 30

INTERESTING_NUMBERS = [0, -0.0, 1, -1, 0.5, 1e-320, -1e-300, 1e-4, 1e4, 1e5, 1e200, -1e200, 1.7e308, -1.7e308,
                       float("nan"), float("inf"), -float("inf"), 2**31, 2**63, -2**63, 10**30, 10**400]


def _clip() -> mf.Motion:
    return mf.load("example:walk").slice(0, 8)


# ---- generic byte mutations ----------------------------------------------------------------------------------------

def mutate_bytes(rng: np.random.Generator, data: bytes, k: int | None = None) -> bytes:
    b = bytearray(data)
    for _ in range(k or int(rng.integers(1, 4))):
        if not b:
            b += bytes(rng.integers(0, 256, int(rng.integers(1, 16)), dtype=np.uint8))
            continue
        op = int(rng.integers(0, 7))
        i = int(rng.integers(0, len(b)))
        if op == 0:  # flip bits
            b[i] ^= 1 << int(rng.integers(0, 8))
        elif op == 1:  # random byte
            b[i] = int(rng.integers(0, 256))
        elif op == 2:  # insert
            b[i:i] = bytes(rng.integers(0, 256, int(rng.integers(1, 9)), dtype=np.uint8))
        elif op == 3:  # delete a range
            del b[i:i + int(rng.integers(1, 64))]
        elif op == 4:  # duplicate a range
            j = min(len(b), i + int(rng.integers(1, 256)))
            b[i:i] = b[i:j]
        elif op == 5:  # truncate
            del b[i:]
        else:  # an interesting byte (0xff, 0x00, 0x7f, 0x80) or little-endian huge integer
            b[i:i + 8] = rng.choice([b"\xff" * 8, b"\x00" * 8, b"\x7f\xff\xff\xff\xff\xff\xff\x7f", b"\x80"])
    return bytes(b)


def _pick(rng, seq):
    return seq[int(rng.integers(0, len(seq)))]


# ---- DeepMimic JSON -------------------------------------------------------------------------------------------------

def deepmimic_base() -> dict:
    return json.loads(deepmimic.dumps(_clip()))


_JSON_VALUES = [*INTERESTING_NUMBERS, "x", "", None, True, False, [], {}, [1.0], [[0.0]], {"a": 1}]


def mutate_deepmimic(rng, doc: dict) -> bytes:
    doc = json.loads(json.dumps(doc))
    frames = doc["Frames"]
    for _ in range(int(rng.integers(1, 4))):
        op = int(rng.integers(0, 9))
        if op <= 2 and frames and isinstance(frames, list):  # a cell
            fr = _pick(rng, frames)
            if isinstance(fr, list) and fr:
                fr[int(rng.integers(0, len(fr)))] = _pick(rng, _JSON_VALUES)
        elif op == 3 and isinstance(frames, list) and frames:  # frame durations
            for fr in frames:
                if isinstance(fr, list) and fr and rng.random() < 0.3:
                    fr[0] = float(_pick(rng, [0.0, 1e-5, 1e-4, 0.0334, 0.5, 10.0, 11.0, -0.03]))
        elif op == 4 and isinstance(frames, list) and frames:  # delete / duplicate / cut / extend a frame
            i = int(rng.integers(0, len(frames)))
            choice = int(rng.integers(0, 4))
            if choice == 0:
                del frames[i]
            elif choice == 1:
                frames.insert(i, frames[i])
            elif choice == 2 and isinstance(frames[i], list):
                frames[i] = frames[i][:int(rng.integers(0, 44))]
            elif isinstance(frames[i], list):
                frames[i] = frames[i] + [0.0]
        elif op == 5:
            v = _pick(rng, [None, 1, "WRAP", "clamp", [], "none", "wrap", "", {"a": 1}])
            if v is None and rng.random() < 0.5:
                doc.pop("Loop", None)
            else:
                doc["Loop"] = v
        elif op == 6:
            doc["Frames"] = frames = _pick(rng, [[], {}, None, "x", 3, [[[0.0] * 44]], [None]])
        elif op == 7 and isinstance(frames, list) and frames:  # nest a cell
            fr = _pick(rng, frames)
            if isinstance(fr, list) and fr:
                j = int(rng.integers(0, len(fr)))
                for _ in range(int(rng.integers(1, 200))):
                    fr[j] = [fr[j]]
        elif op == 8 and isinstance(frames, list) and frames:  # rotate a quaternion to something non-unit
            fr = _pick(rng, frames)
            if isinstance(fr, list) and len(fr) >= 8:
                fr[4:8] = [float(x) for x in rng.choice([0.0, 1e-12, 1e10, 1e300, -1.0], 4)]
    text = json.dumps(doc, allow_nan=True)
    if rng.random() < 0.3:
        return mutate_bytes(rng, text.encode())
    return text.encode()


# ---- BVH ---------------------------------------------------------------------------------------------------------

CMU_NAMES = {"root": "Hips", "chest": "Spine1", "neck": "Head", "left_hip": "LeftUpLeg", "left_knee": "LeftLeg",
             "left_ankle": "LeftFoot", "right_hip": "RightUpLeg", "right_knee": "RightLeg",
             "right_ankle": "RightFoot", "left_shoulder": "LeftArm", "left_elbow": "LeftForeArm",
             "right_shoulder": "RightArm", "right_elbow": "RightForeArm"}


def bvh_base() -> tuple[str, str]:
    """The clip as written by motionfix, and the same file with CMU joint names (the retargeting path)."""
    text = bvh.dumps(_clip())
    cmu = text
    for a, b in CMU_NAMES.items():
        cmu = cmu.replace(f" {a}\n", f" {b}\n")
    return text, cmu


_BVH_TOKENS = ["nan", "inf", "-inf", "1e308", "-1e300", "1e400", "x", "", "0", "-1", "1e-9", "1e9", "{", "}",
               "JOINT", "End", "Site", "OFFSET", "CHANNELS", "ROOT", "MOTION", "Wrotation", "Xposition",
               "Xrotation", "99999999999999999999", "0.0333"]


def mutate_bvh(rng, bases: tuple[str, str]) -> bytes:
    lines = _pick(rng, bases).split("\n")
    motion_at = lines.index("MOTION")
    for _ in range(int(rng.integers(1, 3))):
        op = int(rng.choice(7, p=[0.08, 0.08, 0.16, 0.08, 0.08, 0.12, 0.40]))
        if op == 0:
            lines[motion_at + 1] = "Frames: " + str(_pick(rng, [0, -1, 1, 7, 8, 8, 9, 100, 10**6, 10**12, "abc",
                                                                "1e3", "5 5", 10**400]))
        elif op == 1:
            lines[motion_at + 2] = "Frame Time: " + str(_pick(rng, [0, -1, 1e-9, 1e9, "nan", "x", 0.0333, 1e-3,
                                                                    "0.0083333"]))
        elif op == 2:  # a token anywhere
            i = int(rng.integers(0, len(lines)))
            toks = lines[i].split()
            if toks:
                toks[int(rng.integers(0, len(toks)))] = _pick(rng, _BVH_TOKENS)
                lines[i] = " ".join(toks)
        elif op == 3 and len(lines) > 1:  # delete a line
            del lines[int(rng.integers(0, len(lines)))]
        elif op == 4:  # duplicate a line
            i = int(rng.integers(0, len(lines)))
            lines.insert(i, lines[i])
        elif op == 5:  # a channel list
            cands = [i for i, ln in enumerate(lines) if "CHANNELS" in ln]
            i = _pick(rng, cands)
            k = int(rng.integers(0, 8))
            chans = [_pick(rng, ["Xrotation", "Yrotation", "Zrotation", "Xposition", "Yposition", "Zposition"])
                     for _ in range(k)]
            lines[i] = f"CHANNELS {int(rng.integers(0, 8))} " + " ".join(chans)
        else:  # a value row's numbers
            if motion_at + 3 < len(lines):
                i = int(rng.integers(motion_at + 3, len(lines)))
                toks = lines[i].split()
                if toks:
                    toks[int(rng.integers(0, len(toks)))] = str(_pick(rng, INTERESTING_NUMBERS))
                    lines[i] = " ".join(toks)
    data = "\n".join(lines).encode()
    if rng.random() < 0.15:
        data = mutate_bytes(rng, data)
    return data


# ---- pickled and npz fields ----------------------------------------------------------------------------------------

def hostile_value(rng, like):
    """A replacement for a field that holds ``like`` (an array): of the wrong kind, shape, size or values."""
    a = like if isinstance(like, np.ndarray) else np.zeros(3)
    if a.dtype.kind not in "biuf":
        a = np.zeros(3)
    n = a.shape[0] if a.ndim else 1
    op = int(rng.integers(0, 18))
    if op == 0:
        return None
    if op == 1:
        return _pick(rng, [0, 1.5, "str", b"bytes", True, 10**30, complex(1, 2), range(10**12), [range(10**9)],
                           bytearray(3), {1.0, 2.0}, slice(1, 2)])
    if op == 2:
        return np.zeros((0,) + a.shape[1:])
    if op == 3 and a.ndim:
        return np.zeros((n, (a.shape[-1] if a.ndim > 1 else 1) + 1))
    if op == 4:
        return np.zeros(a.shape + (2,))
    if op == 5 and a.size:
        b = np.array(a, float)
        b.flat[int(rng.integers(0, b.size))] = _pick(rng, [np.nan, np.inf, -np.inf, 1.7e308, 1e200, -1e30])
        return b
    if op == 6:
        return a.tolist() if a.size < 5000 else a
    if op == 7:
        return np.array([None, 1], dtype=object)
    if op == 8 and a.size:
        return np.array(a, np.float16)
    if op == 9:
        return np.array(a, complex) if a.size else a
    if op == 10:
        return np.array(a > 0) if a.size else a
    if op == 11:
        return np.array(7.0)
    if op == 12:
        return np.array(["a", "b"])
    if op == 13:
        return {"nested": a}
    if op == 14 and a.size:
        return np.array(a, float) * float(_pick(rng, [1e6, 1e12, -1e100, 0.0, 1e-300]))
    if op == 15:
        v = [0.0]
        for _ in range(int(rng.integers(1, 60))):
            v = [v, v]
        return v
    if op == 16:
        return np.zeros((n, 1), dtype=[("a", "f8"), ("b", "i4")])
    return np.array(a, np.int64) * int(_pick(rng, [1, 2**40, -1])) if a.size else a


def vibe_base() -> dict:
    return {1: vibe.synthesize(_clip(), [1.0, 1.2, 5.0])}


def mutate_vibe_dict(rng, base: dict) -> object:
    tracks = {k: dict(v) for k, v in base.items()}
    tr = tracks[1]
    for _ in range(int(rng.integers(1, 3))):
        op = int(rng.integers(0, 7))
        key = _pick(rng, sorted(tr))
        if op <= 2:
            tr[key] = hostile_value(rng, tr[key] if tr[key] is not None else np.zeros((8, 2)))
        elif op == 3:
            tr.pop(key, None)
        elif op == 4:  # frame ids
            ids = np.arange(8)
            tr["frame_ids"] = _pick(rng, [ids[::-1], np.array([0, 0, 1, 2, 3, 4, 5, 6]), ids - 100, ids * 0.5,
                                          ids * 300, ids + 2**62, np.array([0, 1, 2, 3, 4, 5, 6, 3000]),
                                          ids.astype(float) + 0.25, np.array([])])
        elif op == 5:
            tracks[_pick(rng, [None, (1, 2), 1.5, "x", 2])] = _pick(rng, [tr, {}, None, [1, 2]])
        else:
            return _pick(rng, [[tracks], None, 1, "x", {}, tracks[1]])
    return tracks


def smpl_base() -> dict:
    poses, trans = smpl.from_humanoid(_clip(), world="z-up")
    return {"poses": poses, "trans": trans, "mocap_framerate": np.array(30.0), "betas": np.zeros(16),
            "gender": np.array("neutral")}


def mutate_fields(rng, base: dict) -> dict:
    d = dict(base)
    for _ in range(int(rng.integers(1, 3))):
        op = int(rng.integers(0, 5))
        key = _pick(rng, sorted(d)) if d else "poses"
        if op <= 2:
            d[key] = hostile_value(rng, d.get(key, np.zeros(3)))
        elif op == 3:
            d.pop(key, None)
        else:
            d[_pick(rng, ["smpl_scaling", "fps", "transl", "body_pose", "global_orient", "smpl_poses"])] = \
                hostile_value(rng, _pick(rng, [np.zeros((8, 69)), np.zeros((8, 3)), np.array([1.0])]))
    return d


def _compress(rng, data: bytes) -> bytes:
    kind = int(rng.integers(0, 6))
    if kind == 1:
        return gzip.compress(data)
    if kind == 2:
        return zlib.compress(data)
    if kind == 3:
        return bz2.compress(data)
    if kind == 4:
        return lzma.compress(data)
    return data


def pickled(rng, obj) -> bytes:
    try:
        data = pickle.dumps(obj, protocol=int(rng.integers(0, 6)))
    except (pickle.PicklingError, TypeError, ValueError):
        data = pickle.dumps(obj, protocol=4)
    if rng.random() < 0.3:
        data = mutate_bytes(rng, data)
    data = _compress(rng, data)
    if rng.random() < 0.1:
        data = mutate_bytes(rng, data)
    return data


def npz_bytes(rng, d: dict, tmp: Path) -> bytes:
    p = tmp / "m.npz"
    arrays = {}
    for k, v in d.items():
        if isinstance(v, np.ndarray):
            arrays[k] = v
        else:  # as an object array (never np.asarray: a shared nested list would be 2**60 numbers)
            arrays[k] = np.empty((), dtype=object)
            arrays[k][()] = v
    (np.savez_compressed if rng.random() < 0.5 else np.savez)(p, **arrays)
    data = p.read_bytes()
    if rng.random() < 0.3:
        data = mutate_bytes(rng, data)
    return data


def npy_bytes(rng, base: np.ndarray, tmp: Path) -> bytes:
    p = tmp / "m.npy"
    op = int(rng.integers(0, 4))
    a = base
    if op == 0:
        a = hostile_value(rng, base)
        if not isinstance(a, np.ndarray):
            v, a = a, np.empty((), dtype=object)
            a[()] = v
    elif op == 1:
        a = base.copy()
        a[int(rng.integers(0, len(a)))] = _pick(rng, [0.0, np.nan, 1e300])
    np.save(p, a, allow_pickle=True)
    data = p.read_bytes()
    if op >= 2 or rng.random() < 0.2:
        data = mutate_bytes(rng, data)
    return data


# ---- 2D keypoints: OpenPose JSON folders, VideoPose3D 2D .npz (read by their own loaders, not motionfix.load) ---

OPENPOSE_FRAMES = Path(__file__).parent / "data" / "openpose_treadmill" / "json_27"


def openpose_base() -> list[dict]:
    files = sorted(OPENPOSE_FRAMES.glob("*.json"))[:4]
    return [json.loads(f.read_text()) for f in files]


def mutate_openpose(rng, docs: list[dict]) -> list[bytes]:
    docs = json.loads(json.dumps(docs))
    doc = _pick(rng, docs)
    for _ in range(int(rng.integers(1, 3))):
        op = int(rng.integers(0, 6))
        people = doc.get("people") if isinstance(doc, dict) else None
        if op == 0 or not isinstance(people, list) or not people:
            doc["people"] = _pick(rng, [None, [], {}, "x", [None], [{}], [[]], [{"pose_keypoints_2d": None}]])
        elif op <= 2:
            person = _pick(rng, people)
            kp = person.get("pose_keypoints_2d") if isinstance(person, dict) else None
            if isinstance(kp, list) and kp:
                kp[int(rng.integers(0, len(kp)))] = _pick(rng, _JSON_VALUES)
        elif op == 3:
            person = _pick(rng, people)
            if isinstance(person, dict):
                person["pose_keypoints_2d"] = _pick(rng, [[], [0.0] * 74, [0.0] * 76, [[0.0] * 3] * 25, "x", 3,
                                                          [0.0] * 75, [1e308] * 75, [float("nan")] * 75])
        elif op == 4:
            people.append(_pick(rng, people))
        else:
            del people[int(rng.integers(0, len(people)))]
    out = [json.dumps(d, allow_nan=True).encode() for d in docs]
    if rng.random() < 0.3:
        i = int(rng.integers(0, len(out)))
        out[i] = mutate_bytes(rng, out[i])
    return out


def load_openpose_folder(folder: Path):
    from data_formats import openpose

    return openpose.load(folder)


def vp2d_base() -> dict:
    rng = np.random.default_rng(0)
    return {"positions_2d": {"demo.mp4": {"custom": [rng.uniform(0, 600, size=(10, 17, 2))]}},
            "metadata": {"layout_name": "coco", "num_joints": 17, "video_metadata": {"demo.mp4": {"w": 640,
                                                                                                  "h": 480}}}}


def d2_base() -> dict:
    rng = np.random.default_rng(1)
    boxes = [np.array([[0, 0, 50, 50, 0.4], [0, 0, 90, 90, 0.95]]) for _ in range(6)]
    kps = [rng.uniform(0, 1, size=(2, 4, 17)) for _ in range(6)]
    return {"boxes": boxes, "keypoints": kps, "metadata": {"w": 1920, "h": 1080}}


def mutate_2d(rng, base: dict) -> dict:
    d = pickle.loads(pickle.dumps(base))
    for _ in range(int(rng.integers(1, 3))):
        op = int(rng.integers(0, 6))
        if "positions_2d" in d and op <= 2:
            v = d["positions_2d"]["demo.mp4"] if isinstance(d["positions_2d"], dict) and "demo.mp4" in \
                d["positions_2d"] else None
            if isinstance(v, dict):
                v["custom"] = _pick(rng, [[hostile_value(rng, np.zeros((10, 17, 2)))], [], None, "x",
                                          hostile_value(rng, np.zeros((10, 17, 2)))])
            else:
                d["positions_2d"] = _pick(rng, [{}, None, {"a": 1, "b": 2}, [1], {"demo.mp4": None}])
        elif "boxes" in d and op <= 2:
            key = _pick(rng, ["boxes", "keypoints"])
            seq = d.get(key)
            if isinstance(seq, list) and seq:
                seq[int(rng.integers(0, len(seq)))] = hostile_value(rng, np.zeros((2, 4, 17)))
            else:
                d[key] = hostile_value(rng, np.zeros((6, 2, 5)))
        elif op == 3:
            d["metadata"] = _pick(rng, [None, {}, {"w": "x", "h": None}, {"w": 10**400, "h": 1}, [1],
                                        {"video_metadata": {"demo.mp4": {"w": [], "h": {}}}}, {"w": 1e308}])
        elif op == 4:
            d.pop(_pick(rng, sorted(d)), None)
        else:
            key = _pick(rng, sorted(d)) if d else "boxes"
            d[key] = hostile_value(rng, np.zeros((6, 2)))
    return d


def npz_objects(rng, d: dict, tmp: Path) -> bytes:
    arrays = {}
    for k, v in d.items():
        if isinstance(v, list):  # per-frame entries, as Detectron2's script saves them
            a = np.empty(len(v), dtype=object)
            for i, x in enumerate(v):
                a[i] = x
            arrays[k] = a
        else:
            arrays[k] = np.empty((), dtype=object)
            arrays[k][()] = v
    p = tmp / "m2d.npz"
    np.savez_compressed(p, **arrays)
    data = p.read_bytes()
    if rng.random() < 0.2:
        data = mutate_bytes(rng, data)
    return data


def load_2d_npz(path: Path):
    return videopose3d.load_2d(path)


def _keypoints_ok(k) -> list[str]:
    bad = []
    if not np.all(np.isfinite(k.confidence)) or k.confidence.min(initial=0) < 0 or k.confidence.max(initial=0) > 1:
        bad.append("confidence")
    seen = k.confidence > 0
    if not np.all(np.isfinite(k.points[seen])):
        bad.append("points (NaN where the confidence is positive)")
    if not np.isfinite(k.fps) or k.fps <= 0:
        bad.append("fps")
    return bad


# ---- the run -----------------------------------------------------------------------------------------------------

def _no_nan(m: mf.Motion) -> list[str]:
    bad = []
    for name, a in [("root_position", m.root_position), ("root_rotation", m.root_rotation),
                    ("confidence", m.confidence), *m.joint_rotations.items()]:
        if not np.all(np.isfinite(a)):
            bad.append(name)
    if not np.isfinite(m.fps) or m.fps <= 0:
        bad.append("fps")
    return bad


#: The child: a fresh interpreter (no threads inherited from the test process) under a 4 GiB address-space limit.
CHILD = r"""
import json, resource, sys, traceback
resource.setrlimit(resource.RLIMIT_AS, (%(as_limit)d, %(as_limit)d))
sys.path.insert(0, %(tests)r)
from pathlib import Path
import test_fuzz as tf
name, n, seed, tmp, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), Path(sys.argv[4]), Path(sys.argv[5])
try:
    ext, factory, _, *loader = tf.FORMATS[name]
    result = tf._run_fuzz(tmp, name, ext, factory(tmp), n, seed, (loader or [None])[0])
except BaseException as e:
    result = {"failures": [(-1, type(e).__name__, "".join(traceback.format_exception(e))[-3000:])],
              "counts": {"loaded": 0, "error": 0}, "slowest": 0.0}
out.write_text(json.dumps(result))
"""


def run_fuzz(tmp: Path, name: str, n: int, seed: int) -> dict:
    """:func:`_run_fuzz` of format ``name`` in a child process under a 4 GiB address-space limit; its peak RSS
    from ``wait4``."""
    out = tmp / f"{name}_{seed}.json"
    root = Path(__file__).resolve().parent.parent
    env = dict(os.environ, OMP_NUM_THREADS="1",
               PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("MOTIONFIX_LIMITS", None)
    script = CHILD % {"as_limit": AS_LIMIT, "tests": str(Path(__file__).resolve().parent)}
    p = subprocess.Popen([sys.executable, "-c", script, name, str(n), str(seed), str(tmp), str(out)], env=env,
                         cwd=str(root), stderr=subprocess.PIPE, stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(p.pid, 0)
    err = p.stderr.read().decode(errors="replace")
    p.stderr.close()
    if not out.exists():
        return {"failures": [(-1, f"the fuzz child died (status {status})", err[-3000:])],
                "counts": {"loaded": 0, "error": 0}, "slowest": 0.0, "rss": usage.ru_maxrss * 1024}
    result = json.loads(out.read_text())
    result["rss"] = usage.ru_maxrss * 1024
    return result


def _run_fuzz(tmp: Path, name: str, ext: str, make, n: int, seed: int, loader=None) -> dict:
    """``make(rng) -> bytes`` mutants, each written to ``tmp/mutant{ext}`` and read by ``motionfix.load`` (or
    ``loader``); ``ext == "/"``: ``make`` returns a list of files' bytes, written as a folder's JSON frames."""
    failures, counts = [], {"loaded": 0, "error": 0}
    slowest = 0.0
    for i in range(n):
        rng = np.random.default_rng([seed, i])
        data = make(rng)
        if ext == "/":
            p = tmp / f"{name}_mutant_{i}"
            p.mkdir()
            for t, b in enumerate(data):
                (p / f"frame_{t:06d}_keypoints.json").write_bytes(b)
        else:
            p = tmp / f"{name}_mutant{ext}"
            p.write_bytes(data)
        t0 = time.perf_counter()
        try:
            with mf.limits.using(**FUZZ_LIMITS):
                m = (loader or mf.load)(p)
        except MotionfixError as e:
            counts["error"] += 1
            if str(p) not in str(e):
                failures.append((i, "error without the file name", str(e)))
        except Exception as e:  # noqa: BLE001 - anything else is a finding
            failures.append((i, type(e).__name__, "".join(traceback.format_exception(e))[-2500:]))
        else:
            counts["loaded"] += 1
            bad = _no_nan(m) if isinstance(m, mf.Motion) else _keypoints_ok(m)
            if bad:
                failures.append((i, "NaN in the loaded motion", ", ".join(bad)))
        dt = time.perf_counter() - t0
        slowest = max(slowest, dt)
        if dt > MAX_SECONDS_PER_MUTANT:
            failures.append((i, f"took {dt:.1f} s", ""))
    return {"failures": failures, "counts": counts, "slowest": slowest}


def _check(result: dict, name: str):
    f = result["failures"]
    msg = "\n\n".join(f"mutant {i}: {kind}\n{detail}" for i, kind, detail in f[:5])
    assert not f, f"{len(f)} of the {name} mutants failed ({result['counts']}):\n{msg}"
    assert result["rss"] < MAX_RSS, result
    assert result["counts"]["error"] > 0  # the mutations do reach the readers' checks


FORMATS = {
    # name: (extension, factory of make(rng) given the tmp folder, default count[, loader])
    "deepmimic": (".txt", lambda tmp: (lambda b: lambda rng: mutate_deepmimic(rng, b))(deepmimic_base()), 300),
    "bvh": (".bvh", lambda tmp: (lambda b: lambda rng: mutate_bvh(rng, b))(bvh_base()), 300),
    "vibe": (".pkl", lambda tmp: (lambda b: lambda rng: pickled(rng, mutate_vibe_dict(rng, b)))(vibe_base()), 200),
    "smpl_pickle": (".pkl", lambda tmp: (lambda b: lambda rng: pickled(rng, mutate_fields(
        rng, {"smpl_poses": b["poses"][:, :72], "smpl_trans": b["trans"]})))(smpl_base()), 150),
    "amass": (".npz", lambda tmp: (lambda b: lambda rng: npz_bytes(rng, mutate_fields(rng, b), tmp))(smpl_base()),
              200),
    "videopose3d": (".npy", lambda tmp: (lambda b: lambda rng: npy_bytes(rng, b, tmp))(
        videopose3d.export_from_motion(_clip())), 200),
    "openpose": ("/", lambda tmp: (lambda b: lambda rng: mutate_openpose(rng, b))(openpose_base()), 150,
                 load_openpose_folder),
    "videopose3d_2d": (".npz", lambda tmp: (lambda bs: lambda rng: npz_objects(rng, mutate_2d(
        rng, bs[int(rng.integers(0, 2))]), tmp))((vp2d_base(), d2_base())), 150, load_2d_npz),
}


DATA = Path(__file__).resolve().parent / "data"


def _bytes_of(path: Path):
    """``make(rng)``: byte-wise mutants (flips, insertions, deletions, duplications, truncation) of a sample file."""
    data = path.read_bytes()
    return lambda rng: mutate_bytes(rng, data)


def _reader(fmt: str):
    return lambda p: mf.load(p, format=fmt)


def _alphapose(p: Path):
    from data_formats import alphapose

    return alphapose.load(p)


#: the readers of issue 27 (estimators, lifters, markers, 2D), byte-wise from their real samples or layout fixtures
FORMATS.update({
    "trc": (".trc", lambda tmp: _bytes_of(DATA / "opencap_walk" / "walk_first120.trc"), 100, _reader("trc")),
    "motionbert": (".npy", lambda tmp: _bytes_of(DATA / "motionbert_cycling" / "X3D_unsmoothed.npy"), 100,
                   _reader("motionbert")),
    "mhformer": (".npz", lambda tmp: _bytes_of(DATA / "mhformer_turnbody" / "output_keypoints_3d.npz"), 100,
                 _reader("mhformer")),
    "wham": (".pkl", lambda tmp: _bytes_of(DATA / "estimator_layouts" / "wham_output.pkl"), 100, _reader("wham")),
    "gvhmr": (".pt", lambda tmp: _bytes_of(DATA / "estimator_layouts" / "hmr4d_results.pt"), 100, _reader("gvhmr")),
    "phalp": (".pkl", lambda tmp: _bytes_of(DATA / "estimator_layouts" / "demo_walk.pkl"), 100, _reader("phalp")),
    "hybrik": (".pk", lambda tmp: _bytes_of(DATA / "estimator_layouts" / "res.pk"), 100, _reader("hybrik")),
    "alphapose": (".json", lambda tmp: _bytes_of(DATA / "alphapose_halpe" / "alphapose-results.json"), 100,
                  _alphapose),
})


@pytest.mark.parametrize("name", sorted(FORMATS))
def test_fuzz(tmp_path, name):
    result = run_fuzz(tmp_path, name, FORMATS[name][2], seed=2026)
    print(f"{name}: {result['counts']}, slowest {result['slowest']:.2f} s, peak RSS {result['rss'] / 2**20:.0f} MB")
    _check(result, name)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(FORMATS))
def test_fuzz_long(tmp_path, name):
    for seed in (1, 2, 3, 4, 5):
        (tmp_path / str(seed)).mkdir()
        result = run_fuzz(tmp_path / str(seed), name, FORMATS[name][2], seed=seed)
        _check(result, f"{name} (seed {seed})")
