"""One person's body: its skeleton, skinned meshes and forward kinematics of batches of states.

The chain it poses (parts, freedoms, limits) is tracker.model.skeleton."""

from __future__ import annotations

from functools import cached_property

import numpy as np

from tracker.io.recording import JOINT_NAMES
from tracker.model.kinematics import ChainTables, chain_tables
from tracker.model.mesh import build_mesh
from tracker.model.proxy import BodyProxy, fit_proxy
from tracker.model.shape import BodyShape
from tracker.model.skeleton import (
    ARM_REST_ANGLE,
    BODY_TO_CAMERA,
    FACTOR_MAP,
    FACTOR_SLOTS,
    LEVELS,
    N_DOF,
    PARENTS,
    PART_NAMES,
    build_skeleton,
    dof_index,
    rotvec_to_matrix,
)
from tracker.model.skin import SkinnedMesh


class BodyModel:
    """One person's body: skeleton, joint limits, skinned meshes; poses batches of states."""

    def __init__(self, shape: BodyShape | None = None, tracking_faces: int | None = None) -> None:
        self.shape = shape or BodyShape()
        self.tracking_faces = tracking_faces
        self.skeleton = build_skeleton(self.shape)
        origins = self.skeleton.joint_origins
        parents = np.array(PARENTS)
        self._offsets = origins - np.where(parents[:, None] >= 0, origins[parents], 0.0)
        self._landmark_parts = np.array([self.skeleton.landmarks[j][0] for j in JOINT_NAMES])
        self._landmark_rest = np.array([self.skeleton.landmarks[j][1] for j in JOINT_NAMES])
        self._samples: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    n_dof = N_DOF
    n_parts = len(PART_NAMES)

    @cached_property
    def tracking_mesh(self) -> SkinnedMesh:
        """The coarse mesh the likelihood renders (~3,000 triangles, or `tracking_faces`)."""
        return build_mesh(self.shape, "tracking", self.tracking_faces)

    @cached_property
    def proxy(self) -> BodyProxy:
        """The tracking mesh as one capsule per part: the solver's free-space samples and
        interpenetration."""
        return fit_proxy(self.tracking_mesh, self.n_parts)

    @cached_property
    def chain_tables(self) -> ChainTables:
        """This skeleton's chain as the solver's kernels take it."""
        return chain_tables(self.skeleton.joint_origins)

    def surface_samples(self, spacing_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The proxy's surface samples about `spacing_m` apart (BodyProxy.surface_samples), made
        once per spacing."""
        key = round(float(spacing_m), 4)
        if key not in self._samples:
            self._samples[key] = self.proxy.surface_samples(key)
        return self._samples[key]

    @cached_property
    def display_mesh(self) -> SkinnedMesh:
        """The finer mesh shown to people."""
        return build_mesh(self.shape, "display")

    def standing_state(
        self, position: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 2.5), yaw: float = 0.0
    ) -> np.ndarray:
        """Upright, arms down by the sides, pelvis at `position` (camera frame), facing the camera
        when yaw = 0."""
        state = np.zeros(N_DOF)
        state[:3] = position
        state[3] = yaw
        arms_down = np.pi / 2 - ARM_REST_ANGLE - 0.2
        state[dof_index("l_shoulder.rz")] = -arms_down
        state[dof_index("r_shoulder.rz")] = arms_down
        state[dof_index("l_elbow.flex")] = 0.15
        state[dof_index("r_elbow.flex")] = 0.15
        return state

    def local_rotations(self, states: np.ndarray) -> np.ndarray:
        """N x D states -> N x B x 3 x 3 rotations of each part relative to its parent.

        Root: camera placement, then yaw about up, pitch about left, roll about forward; then
        each joint's factors in state order. All factors go through Rodrigues' formula in one
        call (the search poses thousands of small batches per frame: per-factor calls cost more
        than the arithmetic).
        """
        states = np.asarray(states, dtype=np.float64)
        n = states.shape[0]
        factors = rotvec_to_matrix((states @ FACTOR_MAP).reshape(n, FACTOR_MAP.shape[1] // 3, 3))
        (_, first_index), *later = FACTOR_SLOTS  # every part has a first factor, root first
        rot = factors[:, first_index]
        rot[:, 0] = BODY_TO_CAMERA @ rot[:, 0]
        for parts, index in later:
            rot[:, parts] = rot[:, parts] @ factors[:, index]
        return rot

    def world_transforms(self, states: np.ndarray) -> np.ndarray:
        """N x D states -> N x B x 4 x 4 world (camera-frame) transforms W^i of every part."""
        states = np.atleast_2d(np.asarray(states, dtype=np.float64))
        n = states.shape[0]
        local = np.zeros((n, self.n_parts, 4, 4))
        local[:, :, :3, :3] = self.local_rotations(states)
        local[:, 1:, :3, 3] = self._offsets[1:]
        local[:, 0, :3, 3] = states[:, :3]
        local[:, :, 3, 3] = 1.0
        world = local  # filled in place, level by level: parents are finished before their children
        for parts, parents in LEVELS:
            world[:, parts] = world[:, parents] @ local[:, parts]
        return world

    def skin_matrices(self, states: np.ndarray) -> np.ndarray:
        """N x D states -> N x B x 4 x 4 matrices carrying rest-pose points to the camera frame."""
        skin = self.world_transforms(states)
        # inv(W_rest^i) is a pure translation by -origin_i since rest frames are unrotated.
        skin[..., :3, 3] -= (skin[..., :3, :3] @ self.skeleton.joint_origins[:, :, None])[..., 0]
        return skin

    def joints(self, states: np.ndarray, world: np.ndarray | None = None) -> np.ndarray:
        """N x D states -> N x 16 x 3 contract joints in the camera frame (metres)."""
        if world is None:
            world = self.world_transforms(states)
        local = self._landmark_rest - self.skeleton.joint_origins[self._landmark_parts]
        w = world[:, self._landmark_parts]
        return np.einsum("njab,jb->nja", w[..., :3, :3], local) + w[..., :3, 3]

    def points_on_parts(self, states: np.ndarray, parts: np.ndarray, rest_points: np.ndarray) -> np.ndarray:
        """Rest-pose points rigidly attached to `parts` -> N x P x 3 camera-frame positions."""
        world = self.world_transforms(states)
        local = rest_points - self.skeleton.joint_origins[parts]
        w = world[:, parts]
        return np.einsum("njab,jb->nja", w[..., :3, :3], local) + w[..., :3, 3]
