"""The restricted unpickler: numeric pickles (plain and joblib, compressed or not) load; code-running ones are refused
before anything runs."""
from __future__ import annotations

import os
import pickle

import joblib
import numpy as np
import pytest

import motionfix as mf
from data_formats import safe_pickle
from motionfix.errors import FormatError, UnsafePickleError


def _payload():
    rng = np.random.default_rng(0)
    return {
        0: {"pose": rng.normal(size=(7, 72)), "frame_ids": np.arange(7), "joints2d": None,
            "f_order": np.asfortranarray(rng.normal(size=(3, 4)).astype(np.float32)),
            "objects": np.array([1, "x", None], dtype=object), "scalar": np.float64(2.5), "name": "track",
            "nested": [(1, 2.0), {"a": np.int32(3)}], "empty": np.zeros((0, 3))},
        "meta": {"set": {1, 2}, "complex": 1 + 2j},
    }


def _assert_same(a, b):
    if isinstance(a, dict):
        assert set(a) == set(b)
        for k in a:
            _assert_same(a[k], b[k])
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape
        if a.dtype == object:
            assert list(a) == list(b)
        else:
            np.testing.assert_array_equal(a, b)
            assert b.flags.f_contiguous == a.flags.f_contiguous or a.ndim < 2
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b) and len(a) == len(b)
        for x, y in zip(a, b):
            _assert_same(x, y)
    else:
        assert a == b and type(a) is type(b)


@pytest.mark.parametrize("compress", [0, 3, ("gzip", 3), ("bz2", 3), ("xz", 3)])
def test_joblib_dumps_load_identically(tmp_path, compress):
    p = tmp_path / "out.pkl"
    joblib.dump(_payload(), p, compress=compress)
    _assert_same(joblib.load(p), safe_pickle.load(p))


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_plain_pickles_of_arrays_load(tmp_path, protocol):
    p = tmp_path / "out.pkl"
    p.write_bytes(pickle.dumps(_payload(), protocol=protocol))
    _assert_same(pickle.loads(p.read_bytes()), safe_pickle.load(p))


def test_shipped_smpl_sample_loads():
    d = safe_pickle.load(os.path.join(os.path.dirname(__file__), "data", "smpl_sample", "sample.pkl"))
    assert d["smpl_poses"].shape == (127, 72) and d["smpl_trans"].shape == (127, 3)


class _Exploit:
    def __init__(self, target):
        self.target = target

    def __reduce__(self):
        return (os.system, (f"touch {self.target}",))


class _EvalExploit:
    def __init__(self, target):
        self.target = target

    def __reduce__(self):
        return (eval, (f"open({str(self.target)!r}, 'w').close()",))


@pytest.mark.parametrize("exploit", [_Exploit, _EvalExploit])
@pytest.mark.parametrize("dumper", ["pickle", "joblib"])
def test_code_running_pickle_is_refused_without_running(tmp_path, exploit, dumper):
    marker = tmp_path / "pwned"
    p = tmp_path / "vibe_output.pkl"
    evil = {1: {"orig_cam": np.zeros((2, 4)), "pose": exploit(marker)}}
    if dumper == "pickle":
        p.write_bytes(pickle.dumps(evil))
    else:
        joblib.dump(evil, p)
    with pytest.raises(UnsafePickleError) as e:
        safe_pickle.load(p)
    assert str(p) in str(e.value)
    assert ("system" in str(e.value)) or ("eval" in str(e.value))
    # through the public reader (sniffed as VIBE by its orig_cam field) as well
    with pytest.raises(UnsafePickleError):
        mf.load(p)
    assert not marker.exists()


def test_unknown_classes_and_subclasses_are_refused(tmp_path):
    from collections import Counter

    p = tmp_path / "c.pkl"
    p.write_bytes(pickle.dumps({"c": Counter("abc")}))
    with pytest.raises(UnsafePickleError, match="collections.Counter"):
        safe_pickle.load(p)
    p.write_bytes(pickle.dumps(np.ma.masked_array([1.0, 2.0])))
    with pytest.raises(UnsafePickleError):
        safe_pickle.load(p)


@pytest.mark.parametrize("cut", [0.3, 0.9])
def test_truncated_pickles_raise_format_error(tmp_path, cut):
    full = tmp_path / "full.pkl"
    joblib.dump(_payload(), full)
    data = full.read_bytes()
    p = tmp_path / "cut.pkl"
    p.write_bytes(data[:int(len(data) * cut)])
    with pytest.raises(FormatError, match="truncated or corrupt"):
        safe_pickle.load(p)


def test_missing_and_empty_files(tmp_path):
    with pytest.raises(FileNotFoundError):
        safe_pickle.load(tmp_path / "nope.pkl")
    (tmp_path / "empty.pkl").write_bytes(b"")
    with pytest.raises(FormatError, match="empty"):
        safe_pickle.load(tmp_path / "empty.pkl")


def test_state_of_allowed_callables_cannot_be_set(tmp_path):
    # GLOBAL _codecs.encode, then BUILD with slot state {"__defaults__": ("abc",)}: would rewrite the function
    key = b"__defaults__"
    data = (b"\x80\x02c_codecs\nencode\nN}X" + len(key).to_bytes(4, "little") + key
            + b"X\x03\x00\x00\x00abc\x85s\x86b.")
    p = tmp_path / "build.pkl"
    p.write_bytes(data)
    with pytest.raises(UnsafePickleError, match="sets the state"):
        safe_pickle.load(p)
