"""Kinematic chain, joint limits and the generated skinned mesh."""

import numpy as np
import pytest
import trimesh

from tracker.io.recording import JOINT_NAMES
from tracker.model.body import BodyModel
from tracker.model.shape import BodyShape
from tracker.model.skeleton import (
    DOF_NAMES,
    LOWER,
    N_DOF,
    PARENTS,
    UPPER,
    clamp_to_limits,
    dof_index,
    matrix_to_rotvec,
    rotvec_to_matrix,
)
from tracker.model.skin import skin_vertices


def random_states(model: BodyModel, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = model.standing_state()
    lo = np.where(np.isfinite(LOWER), LOWER, -np.pi)
    hi = np.where(np.isfinite(UPPER), UPPER, np.pi)
    states = base + 0.5 * rng.uniform(lo - base, hi - base, size=(n, N_DOF))
    states[:, :3] = base[:3] + rng.normal(0, 0.2, size=(n, 3))
    return clamp_to_limits(states)


def test_chain_size_and_names(model: BodyModel) -> None:
    assert 40 <= N_DOF <= 50
    assert model.n_parts == len(PARENTS) == 18
    assert all(PARENTS[i] < i for i in range(1, len(PARENTS)))
    assert len(set(DOF_NAMES)) == N_DOF
    assert len(JOINT_NAMES) == 16


def test_rodrigues_round_trip() -> None:
    rng = np.random.default_rng(1)
    v = rng.normal(size=(100, 3))
    v *= (rng.uniform(0, 3.0, size=100) / np.linalg.norm(v, axis=1))[:, None]
    m = rotvec_to_matrix(v)
    assert np.allclose(m @ np.swapaxes(m, -1, -2), np.eye(3), atol=1e-12)
    assert np.allclose(matrix_to_rotvec(m), v, atol=1e-9)
    assert np.allclose(rotvec_to_matrix(np.zeros(3)), np.eye(3))


def test_world_transforms_compose_parent_then_local(model: BodyModel) -> None:
    states = random_states(model, 5)
    world = model.world_transforms(states)
    rot = model.local_rotations(states)
    origins = model.skeleton.joint_origins
    for b, parent in enumerate(PARENTS):
        if parent < 0:
            continue
        local = np.eye(4)
        local = np.repeat(local[None], len(states), axis=0)
        local[:, :3, :3] = rot[:, b]
        local[:, :3, 3] = origins[b] - origins[parent]
        assert np.allclose(world[:, b], world[:, parent] @ local, atol=1e-12)
    dets = np.linalg.det(world[:, :, :3, :3])
    assert np.allclose(dets, 1.0)


def test_batch_equals_one_at_a_time(model: BodyModel) -> None:
    states = random_states(model, 7, seed=3)
    batch = model.joints(states)
    single = np.stack([model.joints(s[None])[0] for s in states])
    assert np.allclose(batch, single)


def test_bone_lengths_survive_any_pose(model: BodyModel) -> None:
    shape = model.shape
    j = model.joints(random_states(model, 50, seed=4))
    idx = {n: i for i, n in enumerate(JOINT_NAMES)}
    for side in ("left", "right"):
        for a, b, length in (
            ("shoulder", "elbow", shape.upper_arm),
            ("elbow", "wrist", shape.forearm),
            ("hip", "knee", shape.thigh),
            ("knee", "ankle", shape.shin),
        ):
            d = np.linalg.norm(j[:, idx[f"{side}_{a}"]] - j[:, idx[f"{side}_{b}"]], axis=1)
            assert np.allclose(d, length, atol=1e-9)


def test_standing_pose_faces_camera_upright(model: BodyModel) -> None:
    j = model.joints(model.standing_state(position=(0.1, 0.2, 3.0))[None])[0]
    idx = {n: i for i, n in enumerate(JOINT_NAMES)}
    assert np.allclose(j[idx["pelvis"]], [0.1, 0.2, 3.0])
    # Camera y points down: head above pelvis above ankles.
    assert j[idx["head"], 1] < j[idx["neck"], 1] < j[idx["chest"], 1] < j[idx["pelvis"], 1]
    assert j[idx["left_ankle"], 1] > j[idx["pelvis"], 1] + 0.8
    # Facing the camera, the subject's left is on the image's right (+x).
    assert j[idx["left_shoulder"], 0] > j[idx["right_shoulder"], 0]
    assert j[idx["left_hip"], 0] > j[idx["right_hip"], 0]
    # Elbows bend forward: wrists nearer the camera than elbows.
    assert j[idx["left_wrist"], 2] < j[idx["left_elbow"], 2]


def test_knee_and_elbow_bend_the_anatomical_way(model: BodyModel) -> None:
    idx = {n: i for i, n in enumerate(JOINT_NAMES)}
    s = model.standing_state()
    s[dof_index("l_knee.flex")] = 1.5
    s[dof_index("r_hip.rx")] = -1.2  # right thigh forward
    j = model.joints(s[None])[0]
    assert j[idx["left_ankle"], 2] > j[idx["left_knee"], 2] + 0.3  # shin swings backward (away)
    assert j[idx["right_knee"], 2] < j[idx["right_hip"], 2] - 0.3  # knee comes toward camera


def test_limits_clamp() -> None:
    x = np.full(N_DOF, 100.0)
    c = clamp_to_limits(x)
    assert np.all(c <= UPPER)
    assert c[dof_index("l_knee.flex")] == UPPER[dof_index("l_knee.flex")]
    with pytest.raises(KeyError, match="no degree of freedom"):
        dof_index("tail.wag")


def test_tracking_mesh_is_small_closed_and_bound(model: BodyModel) -> None:
    mesh = model.tracking_mesh
    assert 2000 <= mesh.n_faces <= 3000
    tm = trimesh.Trimesh(mesh.rest_vertices, mesh.faces, process=False)
    assert tm.is_watertight
    assert tm.volume > 0  # outward-facing
    assert 0.05 < tm.volume < 0.09  # an adult of 1.75 m is about 0.07 m^3
    height = tm.bounds[1, 1] - tm.bounds[0, 1]
    assert abs(height - model.shape.height) < 0.04
    assert np.allclose(mesh.bone_weights.sum(axis=1), 1.0, atol=1e-5)
    assert mesh.bone_indices.max() < model.n_parts


def test_same_measurements_same_mesh_and_scaling() -> None:
    a = BodyModel(BodyShape.for_height(1.6)).tracking_mesh
    b = BodyModel(BodyShape.for_height(1.6)).tracking_mesh
    assert np.array_equal(a.rest_vertices, b.rest_vertices)
    assert np.array_equal(a.faces, b.faces)
    extent = a.rest_vertices[:, 1].max() - a.rest_vertices[:, 1].min()
    assert abs(extent - 1.6) < 0.04


def test_skinning_moves_forearm_vertices_with_the_forearm(model: BodyModel) -> None:
    mesh = model.tracking_mesh
    s = model.standing_state()
    bent = s.copy()
    bent[dof_index("l_elbow.flex")] = 1.5
    v0 = skin_vertices(mesh, model.skin_matrices(s[None]))[0]
    v1 = skin_vertices(mesh, model.skin_matrices(bent[None]))[0]
    moved = np.linalg.norm(v1 - v0, axis=1) > 0.01
    forearm = 6  # l_forearm
    hand = 7
    owner = mesh.bone_indices[:, 0]
    firm = mesh.bone_weights[:, 0] > 0.9
    assert np.all(moved[((owner == forearm) | (owner == hand)) & firm])
    assert not np.any(moved[(owner == 0) & firm])  # the pelvis stays where it was


@pytest.mark.parametrize("shape", [BodyShape(), BodyShape.for_height(1.5).with_limbs(arm_factor=1.08)])
def test_the_field_taken_near_the_surface_only_gives_the_whole_grids_mesh(shape: BodyShape) -> None:
    """The body surface's field is computed exactly only where the surface may pass; marching
    cubes must still give the very mesh the whole grid gives, and most of the grid is skipped."""
    from skimage.measure import marching_cubes

    from tracker.model.mesh import body_capsules, grid_axes, surface_field, voxel_size, whole_grid_field
    from tracker.model.skeleton import build_skeleton

    caps = body_capsules(shape, build_skeleton(shape))
    axes = grid_axes(caps, voxel_size(shape, "tracking"))
    whole = whole_grid_field(caps, axes)
    field = surface_field(caps, axes)
    assert np.array_equal(np.sign(field), np.sign(whole))
    assert np.mean(field != whole) > 0.5
    got, want = marching_cubes(field, level=0.0), marching_cubes(whole, level=0.0)
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])


def test_bench_mesh_times_both_fields_on_the_same_mesh() -> None:
    from tracker.bench.mesh import field_times, markdown, start_shapes

    assert len(start_shapes()) == 9
    t = field_times(BodyShape(), "tracking")
    assert t["same_mesh"] and t["grid_points"] > 100_000
    assert 0 < t["near_surface_s"] < t["whole_grid_s"]  # about 5x: most of the grid is air
    row = {"resolution": "tracking", "shapes": 1, "grid_points": t["grid_points"], "speedup": 5.0,
           "whole_grid_s": t["whole_grid_s"], "near_surface_s": t["near_surface_s"], "same_mesh": True}
    assert "| tracking | 1 |" in markdown([row])


def test_rest_state_skins_to_rest_mesh(model: BodyModel) -> None:
    mesh = model.tracking_mesh
    v = skin_vertices(mesh, model.skin_matrices(np.zeros((1, N_DOF))))[0]
    expected = mesh.rest_vertices * np.array([1.0, -1.0, -1.0])
    assert np.allclose(v, expected, atol=1e-6)
