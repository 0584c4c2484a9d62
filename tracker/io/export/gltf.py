"""Animated, skinned body of a result as binary glTF 2.0 (`.glb`).

The file holds the fitted body's display mesh (tracker/model/mesh.py) bound by its linear-blend
skinning weights (at most four parts per vertex, tracker/model/skin.py) to a skeleton of 18 joint
nodes, one per body part, and one animation: a rotation per joint node and the root's
translation per frame, sampled at the frame times (LINEAR). Units are metres in the y-up
export frame of tracker/io/export/pose.py. The nodes' own transforms are the first frame's pose,
so viewers that ignore animations show that. Frames without an estimate hold the last pose.
"""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from tracker.io.export.pose import AnimationPoses
from tracker.model.skeleton import PARENTS, PART_NAMES
from tracker.model.skin import SkinnedMesh

_FLOAT, _USHORT, _UINT = 5126, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_TYPES = {1: "SCALAR", 3: "VEC3", 4: "VEC4", 16: "MAT4"}


class _Builder:
    """Collects arrays into one binary buffer and the glTF accessors that describe them."""

    def __init__(self) -> None:
        self.blob = bytearray()
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def add(self, array: np.ndarray, component: int, target: int | None = None,
            bounds: bool = False) -> int:
        """Append (N, K) or (N,) `array`; returns its accessor index."""
        self.blob.extend(b"\0" * (-len(self.blob) % 4))
        data = np.ascontiguousarray(array)
        view = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": data.nbytes}
        if target is not None:
            view["target"] = target
        self.blob.extend(data.tobytes())
        self.views.append(view)
        width = 1 if data.ndim == 1 else int(np.prod(data.shape[1:]))
        accessor = {"bufferView": len(self.views) - 1, "componentType": component,
                    "count": int(data.shape[0]), "type": _TYPES[width]}
        if bounds:
            flat = data.reshape(data.shape[0], -1)
            accessor["min"] = flat.min(axis=0).tolist()
            accessor["max"] = flat.max(axis=0).tolist()
        self.accessors.append(accessor)
        return len(self.accessors) - 1


def _quaternions(rotations: np.ndarray) -> np.ndarray:
    """(T, 3, 3) -> (T, 4) xyzw unit quaternions, signs chosen so neighbours agree (no flips)."""
    q = Rotation.from_matrix(rotations).as_quat()
    sign = np.where(np.einsum("ti,ti->t", q[1:], q[:-1]) < 0, -1.0, 1.0)
    q[1:] *= np.cumprod(sign)[:, None]
    return q


def glb_bytes(poses: AnimationPoses, mesh: SkinnedMesh) -> bytes:
    """The `.glb` file of `poses` skinning `mesh` (rest-pose vertices in the body frame)."""
    import trimesh

    b = _Builder()
    vertices = mesh.rest_vertices.astype(np.float32)
    normals = trimesh.Trimesh(vertices, mesh.faces, process=False).vertex_normals.astype(np.float32)
    attributes = {
        "POSITION": b.add(vertices, _FLOAT, _ARRAY_BUFFER, bounds=True),
        "NORMAL": b.add(normals, _FLOAT, _ARRAY_BUFFER),
        "JOINTS_0": b.add(mesh.bone_indices.astype(np.uint16), _USHORT, _ARRAY_BUFFER),
        "WEIGHTS_0": b.add(mesh.bone_weights.astype(np.float32), _FLOAT, _ARRAY_BUFFER),
    }
    indices = b.add(mesh.faces.astype(np.uint32).ravel(), _UINT, _ELEMENT_ARRAY_BUFFER)

    # Joint nodes 0..17 are the parts; the rest pose puts each part frame at its joint, unrotated,
    # so the inverse bind matrix of part i is a translation by minus its rest joint position.
    origins = poses.body.skeleton.joint_origins
    inverse_bind = np.tile(np.eye(4, dtype=np.float32), (len(PART_NAMES), 1, 1))
    inverse_bind[:, :3, 3] = -origins
    inverse_bind = inverse_bind.transpose(0, 2, 1).reshape(len(PART_NAMES), 16)  # column-major
    ibm = b.add(inverse_bind, _FLOAT)

    n = len(poses)
    times = b.add((np.arange(n) / poses.fps).astype(np.float32), _FLOAT, bounds=True)
    rotations = poses.local_rotations
    offsets = poses.offsets
    nodes, samplers, channels = [], [], []
    for part, name in enumerate(PART_NAMES):
        quats = _quaternions(rotations[:, part])
        node = {"name": name, "rotation": quats[0].tolist(),
                "translation": (poses.root_positions[0] if part == 0 else offsets[part]).tolist()}
        children = [c for c, p in enumerate(PARENTS) if p == part]
        if children:
            node["children"] = children
        nodes.append(node)
        samplers.append({"input": times, "output": b.add(quats.astype(np.float32), _FLOAT),
                         "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": part, "path": "rotation"}})
    samplers.append({"input": times, "output": b.add(poses.root_positions.astype(np.float32), _FLOAT),
                     "interpolation": "LINEAR"})
    channels.append({"sampler": len(samplers) - 1, "target": {"node": 0, "path": "translation"}})
    body_node = len(nodes)
    nodes.append({"name": "body", "mesh": 0, "skin": 0})

    gltf = {
        "asset": {"version": "2.0", "generator": "tofmocap"},
        "scene": 0,
        "scenes": [{"nodes": [body_node, 0]}],
        "nodes": nodes,
        "meshes": [{"name": "body", "primitives": [
            {"attributes": attributes, "indices": indices, "material": 0, "mode": 4}]}],
        "materials": [{"name": "skin", "pbrMetallicRoughness": {
            "baseColorFactor": [0.85, 0.66, 0.55, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.8}}],
        "skins": [{"joints": list(range(len(PART_NAMES))), "inverseBindMatrices": ibm, "skeleton": 0}],
        "animations": [{"name": "tracked", "samplers": samplers, "channels": channels}],
        "buffers": [{"byteLength": len(b.blob)}],
        "bufferViews": b.views,
        "accessors": b.accessors,
    }  # fmt: skip
    text = json.dumps(gltf, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    blob = bytes(b.blob) + b"\0" * (-len(b.blob) % 4)
    total = 12 + 8 + len(text) + 8 + len(blob)
    return b"".join([
        struct.pack("<4sII", b"glTF", 2, total),
        struct.pack("<I4s", len(text), b"JSON"), text,
        struct.pack("<I4s", len(blob), b"BIN\0"), blob,
    ])  # fmt: skip


def write_glb(path: str | os.PathLike[str], poses: AnimationPoses, mesh: SkinnedMesh | None = None) -> None:
    """Write the `.glb` of `poses` to `path`, skinning the body's display mesh unless given one."""
    Path(path).write_bytes(glb_bytes(poses, mesh if mesh is not None else poses.body.display_mesh))
