"""glTF 2.0 ``.glb`` (Khronos gltf-validator, Blender import), FBX through Blender, and BVH in Blender: joint world
positions per frame against ``Motion.kinematics``; format choice, one-line errors and atomic writes of all writers."""
from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest

import motionfix as mf
from data_formats import find_format, writer_for
from data_formats.fbx import blender_environment, blender_executable

HERE = Path(__file__).parent
#: motionfix's y-up world -> Blender's z-up world (its glTF, BVH and FBX importers' default axis conversion)
TO_BLENDER = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
TOLERANCE_M = 0.01  # the issue's 1 cm


@pytest.fixture(scope="module")
def clip():
    """30 frames of the walk at exactly 30 fps (Blender keys frames at integer rates)."""
    return mf.load("example:walk").slice(0, 30).replace(fps=30.0)


def _validator_modules() -> Path | None:
    for d in (os.environ.get("MOTIONFIX_GLTF_VALIDATOR"), Path.home() / ".cache/motionfix/gltf-validator"):
        if d and (Path(d) / "node_modules" / "gltf-validator").is_dir():
            return Path(d) / "node_modules"
    return None


def _blender_dump(path: Path, out: Path, fps: int, first: int, frames: int) -> dict:
    blender = blender_executable()
    cmd = [blender, "-b", "--factory-startup", "--python-exit-code", "1", "--python", str(HERE / "blender_dump.py"),
           "--", str(path), str(out), str(fps), str(first), str(frames)]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=blender_environment())
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    return json.loads(out.read_text())


needs_blender = pytest.mark.skipif(blender_executable() is None, reason="needs Blender on PATH (apt-get install "
                                                                       "blender; .ci/run installs it)")


def _errors(clip, positions: dict[str, list], names) -> dict[str, float]:
    ours = clip.kinematics.positions @ TO_BLENDER.T
    return {n: float(np.linalg.norm(np.array(positions[n]) - ours[:, clip.skeleton.index(n)], axis=-1).max())
            for n in names}


def test_glb_structure(clip, tmp_path):
    data = mf.save(clip, tmp_path / "walk.glb").read_bytes()
    magic, version, length = struct.unpack_from("<4sII", data)
    assert (magic, version, length) == (b"glTF", 2, len(data))
    n_json, kind = struct.unpack_from("<I4s", data, 12)
    doc = json.loads(data[20:20 + n_json])
    assert kind == b"JSON" and doc["asset"]["version"] == "2.0"
    assert [n["name"] for n in doc["nodes"]] == list(clip.skeleton.names)
    assert sum("mesh" in n for n in doc["nodes"]) == sum(bool(j.shapes) for j in clip.skeleton.joints)
    paths = [(c["target"]["node"], c["target"]["path"]) for c in doc["animations"][0]["channels"]]
    assert (0, "translation") in paths and len(paths) == 2 + len(clip.skeleton.movable)


@pytest.mark.skipif(shutil.which("node") is None or _validator_modules() is None,
                    reason="needs node and `npm install gltf-validator` in ~/.cache/motionfix/gltf-validator "
                           "(or MOTIONFIX_GLTF_VALIDATOR); .ci/run installs it")
def test_glb_passes_khronos_gltf_validator(clip, tmp_path):
    glb = mf.save(clip, tmp_path / "walk.glb")
    script = tmp_path / "validate.js"
    script.write_text("const fs = require('fs'); const v = require('gltf-validator');\n"
                      "v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[2])))\n"
                      "  .then(r => console.log(JSON.stringify(r.issues)))\n"
                      "  .catch(e => { console.error(e); process.exit(2); });\n")
    run = subprocess.run(["node", str(script), str(glb)], capture_output=True, text=True, timeout=60,
                         env={**os.environ, "NODE_PATH": str(_validator_modules())})
    assert run.returncode == 0, run.stderr
    issues = json.loads(run.stdout)
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"][:5]


@pytest.mark.blender
@needs_blender
def test_glb_in_blender_joint_positions(clip, tmp_path):
    glb = mf.save(clip, tmp_path / "walk.glb")
    dump = _blender_dump(glb, tmp_path / "dump.json", 30, 0, clip.n_frames)  # glTF: time t at frame t * fps
    err = _errors(clip, dump["objects"], clip.skeleton.names)
    print(f"glb in Blender: max joint position error {1e3 * max(err.values()):.2e} mm")
    assert max(err.values()) < TOLERANCE_M, err


@pytest.mark.blender
@needs_blender
def test_fbx_through_blender_reimported(clip, tmp_path):
    fbx = mf.save(clip, tmp_path / "walk.fbx")
    assert fbx.read_bytes()[:18] == b"Kaydara FBX Binary"
    dump = _blender_dump(fbx, tmp_path / "dump.json", 30, 1, clip.n_frames)  # FBX import starts at frame 1
    err = _errors(clip, dump["objects"], clip.skeleton.names)
    print(f"fbx re-imported in Blender: max joint position error {1e3 * max(err.values()):.2e} mm")
    assert max(err.values()) < TOLERANCE_M, err


@pytest.mark.blender
@needs_blender
def test_bvh_in_blender_joint_positions(clip, tmp_path):
    bvh = mf.save(clip, tmp_path / "walk.bvh")
    dump = _blender_dump(bvh, tmp_path / "dump.json", 30, 1, clip.n_frames)  # BVH import: first frame at 1
    bones = [n for n in clip.skeleton.names if n in dump["bones"]]
    assert len(bones) == len(clip.skeleton.movable) + 1  # every joint but the fixed wrists (End Sites)
    err = _errors(clip, dump["bones"], bones)
    wrists = {f"{s}_wrist": dump["tails"][f"{s}_elbow"] for s in ("left", "right")}  # the elbow bones' tails
    err.update(_errors(clip, wrists, wrists))
    print(f"bvh in Blender: max joint position error {1e3 * max(err.values()):.2e} mm")
    assert max(err.values()) < TOLERANCE_M, err


def test_fbx_without_blender_is_a_one_line_error(clip, tmp_path, monkeypatch):
    monkeypatch.setenv("MOTIONFIX_BLENDER", str(tmp_path / "no-blender-here"))
    with pytest.raises(mf.FormatError, match=r"walk\.fbx: writing FBX needs Blender") as e:
        mf.save(clip, tmp_path / "walk.fbx")
    assert "\n" not in str(e.value) and not (tmp_path / "walk.fbx").exists()


def test_format_choice():
    assert find_format("a.npz", for_writing=True) == "amass"
    assert find_format("a.pkl", for_writing=True) == "mimickit"
    assert find_format("a.glb", for_writing=True) == "glb" and find_format("a.fbx", for_writing=True) == "fbx"
    assert writer_for("a.npz", format="isaaclab").__name__ == "data_formats.isaaclab"
    from data_formats import writable_formats

    assert writable_formats() == {"deepmimic": ".txt", "bvh": ".bvh", "amass": ".npz", "mimickit": ".pkl",
                                  "isaaclab": ".npz", "glb": ".glb", "fbx": ".fbx"}
    with pytest.raises(ValueError, match="unknown format"):
        writer_for("a.npz", format="gltf2")
    with pytest.raises(mf.FormatError, match="does not write them"):
        writer_for("a.pkl", format="vibe")
    with pytest.raises(mf.FormatError, match="written, not read"):
        mf.load(mf.example_path("walk"), format="glb")


@pytest.mark.parametrize("fmt, ext", [("amass", ".npz"), ("mimickit", ".pkl"), ("isaaclab", ".npz"),
                                      ("glb", ".glb"), ("fbx", ".fbx")])
def test_writers_never_overwrite_the_input_and_leave_no_partial_file(tmp_path, fmt, ext):
    src = tmp_path / f"clip{ext}"
    src.write_bytes(b"original")
    motion = mf.load("example:walk").slice(0, 5)
    motion = motion.replace(metadata={**motion.metadata_dict(), "source": str(src)})
    with pytest.raises(ValueError, match="refusing to overwrite the input"):
        mf.save(motion, src, format=fmt)
    assert src.read_bytes() == b"original"
    assert sorted(p.name for p in tmp_path.iterdir()) == [src.name]  # no temporary left behind
