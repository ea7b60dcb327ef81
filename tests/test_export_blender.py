"""The exported BVH and GLB open in Blender with the settings of docs/export.md and animate the
input joints: run in real Blender (the ``bpy`` module from PyPI, ``pip install bpy==4.2.*`` on
Python 3.11, ~500 MB) in a subprocess. Skips when bpy is not installed."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from sceneadapt.export import to_bvh, to_glb
from sceneadapt.export.bvh import BVH_NAMES
from sceneadapt.motion import joints_from_features

pytestmark = pytest.mark.skipif(importlib.util.find_spec("bpy") is None,
                                reason="bpy (Blender as a Python module: pip install 'bpy==4.2.*') is not installed")

BLENDER_SCRIPT = textwrap.dedent("""
    import json, sys
    import bpy
    import numpy as np
    names, jobs = json.loads(sys.argv[1])
    out = {}
    for kind, path, frames in jobs:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        if kind == "bvh":  # the docs' settings
            bpy.ops.import_anim.bvh(filepath=path, target="ARMATURE", global_scale=1.0, frame_start=1,
                                    update_scene_fps=True, update_scene_duration=True, rotate_mode="NATIVE",
                                    axis_forward="-Z", axis_up="Y")
            first = 1
        else:
            bpy.context.scene.render.fps = 20
            bpy.ops.import_scene.gltf(filepath=path)
            first = 0
        arm = next(o for o in bpy.context.scene.objects if o.type == "ARMATURE")
        poses = []
        for t in frames:
            bpy.context.scene.frame_set(first + t)
            # Blender is Z-up: its (x, y, z) is the file's (x, -z, y)
            poses.append([[p[0], p[2], -p[1]] for p in (arm.matrix_world @ arm.pose.bones[n].head for n in names)])
        out[path] = {"fps": bpy.context.scene.render.fps, "bones": len(arm.pose.bones), "poses": poses}
    print("RESULT" + json.dumps(out))
""")


def test_blender_imports_bvh_and_glb(hml_sample, tmp_path):
    clip = np.load(hml_sample / "new_joints" / "012314.npy")
    feats = np.load(hml_sample / "new_joint_vecs" / "000612.npy")
    generated = joints_from_features(feats + np.random.default_rng(0).normal(0, 0.02, feats.shape).astype(np.float32)).numpy()
    frames = [0, 33, 99, 150]
    jobs, refs = [], {}
    for name, joints in (("clip", clip), ("generated", generated)):
        for kind, writer in (("bvh", to_bvh), ("glb", to_glb)):
            path = str(writer(joints, tmp_path / f"{name}.{kind}"))
            jobs.append((kind, path, frames))
            refs[path] = joints[frames]
    run = subprocess.run([sys.executable, "-c", BLENDER_SCRIPT, json.dumps([list(BVH_NAMES), jobs])],
                         capture_output=True, text=True, timeout=300)
    line = next((x for x in run.stdout.splitlines() if x.startswith("RESULT")), None)
    assert line is not None, run.stderr[-3000:]
    result = json.loads(line[len("RESULT"):])
    for path, ref in refs.items():
        got = result[path]
        assert got["bones"] == 22
        assert got["fps"] == 20  # BVH: Update Scene FPS took the file's 20 fps
        assert np.abs(np.array(got["poses"]) - ref).max() < 1e-3, path
