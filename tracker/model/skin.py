"""Skinned meshes: the data the renderers draw, and linear-blend skinning."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SkinnedMesh:
    """A closed triangle mesh bound to the body's parts with up to four weights per vertex.

    rest_vertices: V x 3 float32, metres, body frame of the rest pose.
    faces: F x 3 int32, counter-clockwise seen from outside.
    bone_indices: V x 4 int32, part indices (unused slots have weight 0).
    bone_weights: V x 4 float32, rows sum to 1.
    """

    rest_vertices: np.ndarray
    faces: np.ndarray
    bone_indices: np.ndarray
    bone_weights: np.ndarray

    @property
    def n_vertices(self) -> int:
        return int(self.rest_vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])


def skin_vertices(mesh: SkinnedMesh, skin_matrices: np.ndarray) -> np.ndarray:
    """Pose the mesh: N x B x 4 x 4 skinning matrices -> N x V x 3 vertices.

    A skinning matrix is W_i(X) @ inv(W_i(rest)): it carries a rest-pose point of part i
    to where that part puts it in pose X, so blending them is linear-blend skinning.
    """
    skin_matrices = np.asarray(skin_matrices, dtype=np.float64)
    squeeze = skin_matrices.ndim == 3
    if squeeze:
        skin_matrices = skin_matrices[None]
    # 1. Blend the matrices of each vertex's bones: N x V x 3 x 4.
    blended = np.einsum(
        "vk,nvkij->nvij",
        mesh.bone_weights.astype(np.float64),
        skin_matrices[:, mesh.bone_indices, :3, :],
    )
    # 2. Apply them to the rest positions.
    rest = mesh.rest_vertices.astype(np.float64)
    posed = np.einsum("nvij,vj->nvi", blended[..., :3], rest) + blended[..., 3]
    return posed[0] if squeeze else posed
