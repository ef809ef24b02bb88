"""Headless Blender script behind :mod:`data_formats.fbx`: a ``.glb`` from :mod:`data_formats.gltf` in, FBX out.

Run as ``blender -b --factory-startup --python-exit-code 1 --python blender_export.py -- IN.glb OUT.fbx FPS
FRAMES``: imports the glTF (Blender's own importer), sets the scene to ``FRAMES`` frames at ``FPS`` (an integer
rate and ``fps_base`` for the exact one) and exports FBX with the animation baked on every frame (objects: the joint
nodes, their collision meshes). Runs inside Blender's Python: no motionfix imports.
"""
import sys

import bpy

args = sys.argv[sys.argv.index("--") + 1:]
src, dst, fps, frames = args[0], args[1], float(args[2]), int(args[3])

# Blender 3.4's glTF importer uses ``numpy.bool``, which numpy >= 1.24 removed
import numpy  # noqa: E402

if getattr(numpy, "bool", None) is not bool:
    numpy.bool = bool

bpy.ops.wm.read_factory_settings(use_empty=True)
scene = bpy.context.scene
rate = max(1, int(round(fps)))
scene.render.fps = rate
scene.render.fps_base = rate / fps
bpy.ops.import_scene.gltf(filepath=src)
scene.frame_start = 0
scene.frame_end = frames - 1
bpy.ops.export_scene.fbx(filepath=dst, object_types={"EMPTY", "MESH"}, bake_anim=True,
                         bake_anim_use_all_bones=False, bake_anim_use_nla_strips=False,
                         bake_anim_use_all_actions=False, bake_anim_force_startend_keying=True,
                         bake_anim_step=1.0, bake_anim_simplify_factor=0.0, add_leaf_bones=False)
