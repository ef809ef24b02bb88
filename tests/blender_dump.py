"""Blender script for the writer tests: import a motion file and dump world positions per frame as JSON.

Run headless: ``blender -b --factory-startup --python-exit-code 1 --python tests/blender_dump.py -- IN OUT.json FPS
FIRST FRAMES``. ``IN`` is ``.glb``, ``.fbx`` or ``.bvh`` (imported with Blender's default settings; the scene's frame rate
is set to ``FPS`` first). ``OUT.json``: ``{"objects": {name: [[x, y, z] per frame]}, "bones": {name: [...]},
"tails": {name: [...]}}`` in Blender's z-up world, at frames FIRST .. FIRST + FRAMES - 1 (Blender's glTF importer
puts time t at frame t * FPS, its BVH importer the first BVH frame at frame 1).
"""
import builtins
import json
import sys

import bpy

args = sys.argv[sys.argv.index("--") + 1:]
src, out, fps, first, frames = args[0], args[1], int(args[2]), int(args[3]), int(args[4])

# Debian's Blender 3.4 BVH importer opens files with mode "rU", which Python 3.11 removed
_open = builtins.open


def _open_without_u(file, mode="r", *a, **k):
    if isinstance(mode, str) and "U" in mode:
        mode = mode.replace("U", "") or "r"
    return _open(file, mode, *a, **k)


builtins.open = _open_without_u

# its glTF importer uses ``numpy.bool``, which numpy 1.24 (Debian's python3-numpy) removed
import numpy  # noqa: E402

if not hasattr(numpy, "bool") or numpy.bool is not bool:
    try:
        numpy.bool = bool
    except Exception:
        pass

bpy.ops.wm.read_factory_settings(use_empty=True)
scene = bpy.context.scene
scene.render.fps = fps
scene.render.fps_base = 1.0
ext = src.rsplit(".", 1)[-1].lower()
if ext == "glb":
    bpy.ops.import_scene.gltf(filepath=src)
elif ext == "fbx":
    bpy.ops.import_scene.fbx(filepath=src)
elif ext == "bvh":
    bpy.ops.import_anim.bvh(filepath=src)
else:
    raise SystemExit(f"unknown extension {ext}")

result = {"objects": {}, "bones": {}, "tails": {}}
for f in range(first, first + frames):
    scene.frame_set(f)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    for ob in scene.objects:
        result["objects"].setdefault(ob.name, []).append(list(ob.matrix_world.translation))
        if ob.type == "ARMATURE":
            for pb in ob.pose.bones:
                result["bones"].setdefault(pb.name, []).append(list(ob.matrix_world @ pb.head))
                result["tails"].setdefault(pb.name, []).append(list(ob.matrix_world @ pb.tail))
with _open(out, "w") as fh:
    json.dump(result, fh)
