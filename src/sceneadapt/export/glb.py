"""``to_glb``: a motion as a glTF 2.0 binary (pygltflib): a skinned stick skeleton animated over
time with glTF animation channels, and optionally the scene mesh.

Nodes: the 22 joints (T2M order, BVH names, the pelvis the root of the hierarchy), then the
skinned ``skeleton`` mesh node, then (with a scene) one ``scene`` mesh node. The skeleton mesh
is a Blender-style octahedral bone per bone (its base skinned to the parent joint, its tip to the
child joint, so the tip sits exactly on the child) plus a small sphere skinned to each joint.
Joint rotations come from :mod:`sceneadapt.export.rig` (the motion package's IK); translation
channels are written for every joint when the skeleton is not rigid (as in BVH ``"auto"``), so
the animated joints are the input joints. Keys sit at ``t / fps`` for the T frames plus one
holding the last pose at ``T / fps``: the animation lasts ``frames / fps`` like the video.
"""

from __future__ import annotations

from os import PathLike
from pathlib import Path

import numpy as np
import pygltflib as gl
import trimesh
from scipy.spatial.transform import Rotation

from sceneadapt.errors import InputError
from sceneadapt.export.bvh import BVH_NAMES
from sceneadapt.export.motion_input import as_joints, check_fps, check_suffix, output_errors
from sceneadapt.export.rig import CHILDREN, PARENTS, TOLERANCE, Rig, joint_translations, solve_rig
from sceneadapt.export.scene_geometry import surface_mesh
from sceneadapt.io import atomic_write
from sceneadapt.motion.quaternion import qfix

SKELETON_RGBA = (0.24, 0.24, 0.26, 1.0)
JOINT_RADIUS = 0.025  # metres
_BONE_WIDTH = 0.12  # octahedron half-width as a fraction of the bone length (Blender's look)


def _octahedral_bone(head: np.ndarray, tail: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flat-shaded octahedral bone from ``head`` to ``tail``: (24, 3) vertices, (24, 3) normals,
    (24,) bool "at the tail"."""
    axis = tail - head
    length = np.linalg.norm(axis)
    d = axis / length
    helper = np.eye(3)[np.argmin(np.abs(d))]
    e1 = np.cross(d, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    w = _BONE_WIDTH * length
    ring = head + 0.15 * axis + w * np.stack([e1, e2, -e1, -e2])
    verts, tails = [], []
    for k in range(4):
        a, b = ring[k], ring[(k + 1) % 4]
        verts += [head, b, a, a, b, tail]  # two triangles per ring edge, facing outward
        tails += [False, False, False, False, False, True]
    v = np.array(verts)
    tri = v.reshape(-1, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return v, np.repeat(n, 3, axis=0), np.array(tails)


def _skeleton_mesh(rest_world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Bind-pose geometry: positions (V, 3), normals (V, 3), joint index (V,), triangle indices (F, 3)."""
    pos, nrm, joint = [], [], []
    for c in range(1, len(PARENTS)):
        p = PARENTS[c]
        v, n, at_tail = _octahedral_bone(rest_world[p], rest_world[c])
        pos.append(v)
        nrm.append(n)
        joint.append(np.where(at_tail, c, p))
    sphere = trimesh.creation.icosphere(subdivisions=1, radius=JOINT_RADIUS)
    sv, sn = np.asarray(sphere.vertices), np.asarray(sphere.vertex_normals)
    faces = [np.arange(sum(len(v) for v in pos)).reshape(-1, 3)]
    offset = faces[0].size
    for j in range(len(PARENTS)):
        pos.append(sv + rest_world[j])
        nrm.append(sn)
        joint.append(np.full(len(sv), j))
        faces.append(np.asarray(sphere.faces) + offset)
        offset += len(sv)
    return (np.concatenate(pos).astype(np.float32), np.concatenate(nrm).astype(np.float32),
            np.concatenate(joint), np.concatenate(faces).astype(np.uint32))


class _Blob:
    """Accumulates binary data with 4-byte alignment and makes accessors for it."""

    def __init__(self, doc: gl.GLTF2):
        self.doc, self.data = doc, bytearray()

    def accessor(self, array: np.ndarray, kind: str, target: int | None = None, minmax: bool = False) -> int:
        array = np.ascontiguousarray(array)
        ctype = {np.dtype(np.float32): gl.FLOAT, np.dtype(np.uint32): gl.UNSIGNED_INT,
                 np.dtype(np.uint16): gl.UNSIGNED_SHORT, np.dtype(np.uint8): gl.UNSIGNED_BYTE}[array.dtype]
        while len(self.data) % 4:
            self.data.append(0)
        self.doc.bufferViews.append(
            gl.BufferView(buffer=0, byteOffset=len(self.data), byteLength=array.nbytes, target=target))
        self.data += array.tobytes()
        count = array.shape[0]
        flat = array.reshape(count, -1)
        acc = gl.Accessor(bufferView=len(self.doc.bufferViews) - 1, componentType=ctype, count=count, type=kind)
        if minmax:
            acc.min, acc.max = flat.min(0).tolist(), flat.max(0).tolist()
        self.doc.accessors.append(acc)
        return len(self.doc.accessors) - 1


def _add_scene_mesh(doc: gl.GLTF2, blob: _Blob, mesh: trimesh.Trimesh) -> int:
    v = np.asarray(mesh.vertices, dtype=np.float32)
    if not np.isfinite(v).all():
        raise InputError(None, "scene mesh has NaN/inf vertices")
    n = np.asarray(mesh.vertex_normals, dtype=np.float32)
    f = np.asarray(mesh.faces, dtype=np.uint32).reshape(-1)
    attrs = gl.Attributes(POSITION=blob.accessor(v, gl.VEC3, gl.ARRAY_BUFFER, minmax=True),
                          NORMAL=blob.accessor(n, gl.VEC3, gl.ARRAY_BUFFER))
    doc.materials.append(gl.Material(name="scene", pbrMetallicRoughness=gl.PbrMetallicRoughness(
        baseColorFactor=[0.78, 0.78, 0.8, 1.0], metallicFactor=0.0, roughnessFactor=0.9), doubleSided=True))
    prim = gl.Primitive(attributes=attrs, indices=blob.accessor(f, gl.SCALAR, gl.ELEMENT_ARRAY_BUFFER),
                        material=len(doc.materials) - 1)
    doc.meshes.append(gl.Mesh(name="scene", primitives=[prim]))
    doc.nodes.append(gl.Node(name="scene", mesh=len(doc.meshes) - 1))
    return len(doc.nodes) - 1


def glb_document(rig: Rig, fps: float, translations: bool, scene: object = None) -> tuple[gl.GLTF2, bytes]:
    """The glTF document and its binary buffer for a solved rig."""
    doc = gl.GLTF2(asset=gl.Asset(generator="sceneadapt.export.glb", version="2.0"))
    blob = _Blob(doc)
    J, T = len(PARENTS), rig.num_frames
    rest_world = np.zeros((J, 3))
    for j in range(1, J):
        rest_world[j] = rest_world[PARENTS[j]] + rig.offsets[j]
    rest_world[:, 1] -= rest_world[:, 1].min()  # bind pose standing on the floor
    quat = Rotation.from_matrix(rig.local_rotations.reshape(-1, 3, 3)).as_quat().reshape(T, J, 4)  # XYZW
    quat = qfix(quat)  # continuous signs over time, so LINEAR (slerp) keys take the short way
    local_t = rig.local_translations.copy()
    if not translations:
        local_t[:, 1:] = rig.offsets[1:]
    for j in range(J):
        doc.nodes.append(gl.Node(name=BVH_NAMES[j], children=list(CHILDREN[j]),
                                 translation=local_t[0, j].tolist(), rotation=quat[0, j].tolist()))

    pos, nrm, joint, faces = _skeleton_mesh(rest_world)
    weights = np.zeros((len(pos), 4), np.float32)
    weights[:, 0] = 1.0
    joints4 = np.zeros((len(pos), 4), np.uint8)
    joints4[:, 0] = joint
    attrs = gl.Attributes(POSITION=blob.accessor(pos, gl.VEC3, gl.ARRAY_BUFFER, minmax=True),
                          NORMAL=blob.accessor(nrm, gl.VEC3, gl.ARRAY_BUFFER),
                          JOINTS_0=blob.accessor(joints4, gl.VEC4, gl.ARRAY_BUFFER),
                          WEIGHTS_0=blob.accessor(weights, gl.VEC4, gl.ARRAY_BUFFER))
    doc.materials.append(gl.Material(name="skeleton", pbrMetallicRoughness=gl.PbrMetallicRoughness(
        baseColorFactor=list(SKELETON_RGBA), metallicFactor=0.0, roughnessFactor=0.6)))
    doc.meshes.append(gl.Mesh(name="skeleton", primitives=[gl.Primitive(
        attributes=attrs, indices=blob.accessor(faces.reshape(-1), gl.SCALAR, gl.ELEMENT_ARRAY_BUFFER), material=0)]))
    inverse_bind = np.tile(np.eye(4, dtype=np.float32), (J, 1, 1))
    inverse_bind[:, 3, :3] = -rest_world  # column-major storage of a translation by -rest_world
    doc.skins.append(gl.Skin(name="skeleton", joints=list(range(J)), skeleton=0,
                             inverseBindMatrices=blob.accessor(inverse_bind.reshape(J, 16), gl.MAT4)))
    doc.nodes.append(gl.Node(name="skeleton", mesh=0, skin=0))
    roots = [0, J]
    if scene is not None:
        roots.append(_add_scene_mesh(doc, blob, surface_mesh(scene)))
    doc.scenes.append(gl.Scene(name="sceneadapt", nodes=roots))
    doc.scene = 0

    # keys at t / fps plus one holding the last pose, so the clip lasts T / fps
    times = np.arange(T + 1, dtype=np.float32) / np.float32(fps)
    hold = np.concatenate([np.arange(T), [T - 1]])
    t_acc = blob.accessor(times, gl.SCALAR, minmax=True)
    samplers, channels = [], []
    tracks = [(j, "rotation", quat[hold, j], gl.VEC4) for j in range(J)]
    tracks += [(j, "translation", local_t[hold, j], gl.VEC3) for j in (range(J) if translations else [0])]
    for node, target, values, kind in tracks:
        out = blob.accessor(values.astype(np.float32), kind)
        samplers.append(gl.AnimationSampler(input=t_acc, output=out, interpolation="LINEAR"))
        channels.append(gl.AnimationChannel(sampler=len(samplers) - 1,
                                            target=gl.AnimationChannelTarget(node=node, path=target)))
    doc.animations.append(gl.Animation(name="motion", samplers=samplers, channels=channels))
    doc.buffers.append(gl.Buffer(byteLength=len(blob.data)))
    return doc, bytes(blob.data)


def to_glb(
    motion: object,
    path: str | PathLike,
    scene: object = None,
    fps: float = 20.0,
    *,
    abs_root: bool = False,
    offsets: str = "fit",
    translations: str = "auto",
    tolerance: float = TOLERANCE,
) -> Path:
    """Write ``motion`` (joints (T, 22, 3) or features (T, 263)) as a ``.glb``, with ``scene``
    (an OccupancyGrid, a mesh path, ``Trimesh`` or list of parts) when given.

    ``offsets`` / ``translations`` / ``tolerance`` as for :func:`~sceneadapt.export.bvh.to_bvh`.
    The file appears only when complete (temporary name + rename). Returns ``path``.
    """
    path = check_suffix(path, (".glb",))
    fps = check_fps(fps, path)
    rig = solve_rig(as_joints(motion, abs_root=abs_root, where=path), offsets=offsets, where=path)
    with_translations = joint_translations(rig, translations, tolerance, path)
    doc, data = glb_document(rig, fps, with_translations, scene)
    doc.set_binary_blob(data)
    with output_errors(path), atomic_write(path, "wb") as f:
        f.write(b"".join(doc.save_to_bytes()))
    return path
