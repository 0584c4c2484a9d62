"""Exports of a result: BVH that re-imports to the same joints, CSV with a mask, skinned glTF."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh
from helpers import flat_recording

from tracker.__main__ import main
from tracker.bench.bvh import parse_bvh
from tracker.io.export.bvh import write_bvh
from tracker.io.export.csv import joints_csv, result_csv
from tracker.io.export.gltf import glb_bytes
from tracker.io.export.pose import CAMERA_TO_EXPORT, ExportError, animation_poses
from tracker.io.recording import JOINT_NAMES
from tracker.io.results import TrackResult, save_result
from tracker.model.body import BodyModel
from tracker.model.shape import BodyShape
from tracker.model.skeleton import LOWER, PARENTS, PART_NAMES, PARTS, UPPER, bone_ends
from tracker.model.skin import SkinnedMesh, skin_vertices

T, LOST = 6, 3  # frame LOST has no estimate
SHAPE = BodyShape.for_height(1.68).with_limbs(arm_factor=1.05, leg_factor=0.97)


@pytest.fixture(scope="module")
def body() -> BodyModel:
    return BodyModel(SHAPE)


@pytest.fixture(scope="module")
def states(body: BodyModel) -> np.ndarray:
    """Random poses within the joint limits (wide turns included), pelvis about 3 m away."""
    rng = np.random.default_rng(7)
    lo, hi = np.maximum(LOWER, -2.5), np.minimum(UPPER, 2.5)
    s = rng.uniform(lo, hi, (T, len(LOWER)))
    s[:, :3] = rng.uniform([-0.5, -0.2, 2.5], [0.5, 0.2, 3.5], (T, 3))
    s[:, 3] = rng.uniform(-3.0, 3.0, T)
    s[LOST] = np.nan
    return s.astype(np.float32).astype(np.float64)  # as a result file stores them


def make_result(body: BodyModel, states: np.ndarray) -> TrackResult:
    ok = np.isfinite(states).all(axis=1)
    joints = np.full((T, 16, 3), np.nan)
    joints[ok] = body.joints(states[ok])
    status = np.where(ok, "tracking", "lost")
    return TrackResult(joints=joints, frame_seconds=np.full(T, 0.2), state=states,
                       log_likelihood=np.zeros(T), params="{}",
                       extras={"body_shape": np.array(SHAPE.to_json()), "status": status})


TURN = np.diag([1.0, -1.0, -1.0, 1.0])  # camera frame -> y up, as 4x4


def held(states: np.ndarray) -> np.ndarray:
    """The states with the lost frame holding the last pose."""
    out = states.copy()
    out[LOST] = states[LOST - 1]
    return out


def expected_export(body: BodyModel, states: np.ndarray) -> np.ndarray:
    """(T, B, 4, 4) part transforms in the y-up export frame."""
    return TURN @ body.world_transforms(held(states))


def test_bvh_reimports_with_the_same_joint_positions(body: BodyModel, states: np.ndarray,
                                                     tmp_path: Path) -> None:
    path = tmp_path / "take.bvh"
    write_bvh(path, animation_poses(make_result(body, states), fps=25.0))
    bvh = parse_bvh(path)
    assert bvh.frame_time == pytest.approx(0.04) and bvh.n_frames == T
    world = expected_export(body, states)
    ends = bone_ends(body.skeleton)
    checked = 0
    for j, name in enumerate(bvh.skeleton.names):
        if name.endswith("_End"):
            part = PARTS[name[:-4]]
            want = np.einsum("tij,j->ti", world[:, part, :3, :3], ends[part]) + world[:, part, :3, 3]
        else:
            want = world[:, PARTS[name], :3, 3]
        got = bvh.positions[:, j] / 100.0  # centimetres
        assert np.abs(got - want).max() < 1e-3, name
        checked += 1
    assert checked == len(PART_NAMES) + 5  # 18 parts and the crown, fingertips and toes
    np.testing.assert_allclose(bvh.positions[LOST], bvh.positions[LOST - 1])  # held pose
    # In the zero pose the subject stands upright facing +z, left hand on +x.
    rest = dict(zip(bvh.skeleton.names, bvh.rest_positions, strict=True))
    torso_cm = 100 * (SHAPE.lumbar_height + SHAPE.spine_lower + SHAPE.spine_upper)
    assert rest["head"][1] == pytest.approx(torso_cm, abs=1e-4)  # the neck joint above the pelvis
    assert rest["l_hand"][0] > 0 > rest["r_hand"][0] and rest["l_foot_End"][2] > rest["l_foot"][2]


def test_camera_to_export_frame_is_a_rotation() -> None:
    assert np.allclose(CAMERA_TO_EXPORT @ CAMERA_TO_EXPORT.T, np.eye(3))
    assert np.linalg.det(CAMERA_TO_EXPORT) == pytest.approx(1.0)


def test_a_result_without_estimates_cannot_be_animated(body: BodyModel, states: np.ndarray) -> None:
    with pytest.raises(ExportError, match="no frame with an estimate"):
        animation_poses(make_result(body, np.full_like(states, np.nan)), 25.0)


def test_first_frames_without_estimate_take_the_first_pose(body: BodyModel, states: np.ndarray) -> None:
    late = states.copy()
    late[:2] = np.nan
    poses = animation_poses(make_result(body, late), 25.0)
    np.testing.assert_array_equal(poses.states[0], states[2])
    assert poses.estimated.tolist() == [False, False, True, False, True, True]


def test_csv_has_the_joints_a_mask_and_times(body: BodyModel, states: np.ndarray) -> None:
    result = make_result(body, states)
    lines = result_csv(result, np.arange(T) * 0.04).splitlines()
    header = lines[0].split(",")
    assert header[:4] == ["frame", "time_s", "status", "estimated"]
    assert header[4:] == [f"{j}_{a}" for j in JOINT_NAMES for a in "xyz"]
    assert len(lines) == T + 1
    row = lines[2].split(",")
    assert row[:4] == ["1", "0.040000", "tracking", "1"]
    np.testing.assert_allclose([float(v) for v in row[4:]], result.joints[1].ravel(), atol=1e-5)
    lost = lines[1 + LOST].split(",")
    assert lost[2:4] == ["lost", "0"] and lost[4:] == [""] * 48
    assert joints_csv(result.joints).splitlines()[0].startswith("frame,head_x,head_y,head_z")


def tiny_mesh(body: BodyModel) -> SkinnedMesh:
    """A small tetrahedron on each part's bone; the vertices between parts blend two weights."""
    origins = body.skeleton.joint_origins
    ends = bone_ends(body.skeleton)
    verts, faces, idx, wts = [], [], [], []
    for b in range(len(PART_NAMES)):
        base = origins[b] + 0.5 * ends[b]
        corner = base + 0.03 * np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
        n = len(verts)
        verts.extend(corner)
        faces.extend([[n, n + 2, n + 1], [n, n + 1, n + 3], [n, n + 3, n + 2], [n + 1, n + 2, n + 3]])
        parent = max(0, PARENTS[b])
        for k in range(4):
            idx.append([b, parent, 0, 0])
            wts.append([1.0, 0.0, 0.0, 0.0] if k else [0.6, 0.4, 0.0, 0.0])
    return SkinnedMesh(np.array(verts, np.float32), np.array(faces, np.int32),
                       np.array(idx, np.int32), np.array(wts, np.float32))


def read_glb(data: bytes) -> tuple[dict, bytes]:
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    assert magic == b"glTF" and version == 2 and length == len(data)
    json_len, kind = struct.unpack_from("<I4s", data, 12)
    assert kind == b"JSON"
    gltf = json.loads(data[20 : 20 + json_len])
    bin_len, kind = struct.unpack_from("<I4s", data, 20 + json_len)
    assert kind == b"BIN\0"
    return gltf, data[28 + json_len : 28 + json_len + bin_len]


def accessor(gltf: dict, blob: bytes, index: int) -> np.ndarray:
    a = gltf["accessors"][index]
    view = gltf["bufferViews"][a["bufferView"]]
    dtype = {5126: np.float32, 5123: np.uint16, 5125: np.uint32}[a["componentType"]]
    width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}[a["type"]]
    flat = np.frombuffer(blob, dtype, a["count"] * width, view["byteOffset"])
    return flat.reshape(a["count"], width) if width > 1 else flat


def node_worlds(nodes: list[dict], trs: dict[int, tuple[np.ndarray, np.ndarray]]) -> dict[int, np.ndarray]:
    """World matrices of the joint nodes from per-node (translation, xyzw rotation)."""
    from scipy.spatial.transform import Rotation

    out: dict[int, np.ndarray] = {}

    def walk(i: int, parent: np.ndarray) -> None:
        t, q = trs[i]
        local = np.eye(4)
        local[:3, :3] = Rotation.from_quat(q).as_matrix()
        local[:3, 3] = t
        out[i] = parent @ local
        for c in nodes[i].get("children", []):
            walk(c, out[i])

    walk(0, np.eye(4))
    return out


def test_gltf_animation_gives_the_joint_positions_and_skin(body: BodyModel, states: np.ndarray,
                                                           tmp_path: Path) -> None:
    mesh = tiny_mesh(body)
    poses = animation_poses(make_result(body, states), fps=20.0)
    data = glb_bytes(poses, mesh)
    gltf, blob = read_glb(data)
    nodes = gltf["nodes"]
    assert [n["name"] for n in nodes[:18]] == list(PART_NAMES)
    world = expected_export(body, states)

    # The animation's samples at each frame time give every joint where the body model puts it.
    anim = gltf["animations"][0]
    times = accessor(gltf, blob, anim["samplers"][0]["input"])
    np.testing.assert_allclose(times, np.arange(T) / 20.0, atol=1e-6)
    samples = {(c["target"]["node"], c["target"]["path"]):
               accessor(gltf, blob, anim["samplers"][c["sampler"]]["output"]) for c in anim["channels"]}
    ibm = accessor(gltf, blob, gltf["skins"][0]["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
    rest = accessor(gltf, blob, gltf["meshes"][0]["primitives"][0]["attributes"]["POSITION"])
    for k in range(T):
        trs = {i: (samples[(0, "translation")][k] if i == 0 else np.array(nodes[i]["translation"]),
                   samples[(i, "rotation")][k]) for i in range(18)}
        joints = node_worlds(nodes, trs)
        got = np.array([joints[i][:3, 3] for i in range(18)])
        assert np.abs(got - world[k, :, :3, 3]).max() < 1e-3, k
        # glTF skinning (joint world x inverse bind) matches the project's own skinning.
        skin = np.array([joints[i] @ ibm[i] for i in range(18)])
        expected = skin_vertices(mesh, TURN @ body.skin_matrices(held(states)[k : k + 1])[0])
        blended = np.einsum("vk,vkij->vij", mesh.bone_weights, skin[mesh.bone_indices])
        posed = np.einsum("vij,vj->vi", blended[..., :3, :3], rest) + blended[..., :3, 3]
        assert np.abs(posed - expected).max() < 1e-3

    # trimesh reads the file; the nodes' static transforms are the first frame's pose.
    path = tmp_path / "take.glb"
    path.write_bytes(data)
    scene = trimesh.load(path, force="scene")
    assert sum(len(g.vertices) for g in scene.geometry.values()) == len(mesh.rest_vertices)
    for name in ("pelvis", "head", "l_hand", "r_foot"):
        matrix, _ = scene.graph.get(name)
        assert np.abs(matrix[:3, 3] - world[0, PARTS[name], :3, 3]).max() < 1e-3, name


def test_export_command_writes_each_format(body: BodyModel, states: np.ndarray, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    res = tmp_path / "take.npz"
    save_result(res, make_result(body, states))
    rec = tmp_path / "rec.npz"
    flat_recording(rec, T, 30, start=10.0)
    assert main(["export", str(res), "--format", "bvh", "--recording", str(rec)]) == 0
    assert parse_bvh(tmp_path / "take.bvh").frame_time == pytest.approx(1 / 30)
    assert main(["export", str(res), "--format", "csv", "--out", str(tmp_path / "j.csv"), "--fps", "10"]) == 0
    assert (tmp_path / "j.csv").read_text().splitlines()[2].startswith("1,0.100000,tracking,1,")
    assert main(["export", str(res), "--format", "csv", "--out", str(tmp_path / "n.csv")]) == 0
    assert (tmp_path / "n.csv").read_text().startswith("frame,status,estimated,head_x")
    capsys.readouterr()
    short = tmp_path / "short.npz"
    flat_recording(short, 2, 10)
    assert main(["export", str(res), "--format", "bvh", "--recording", str(short)]) == 2
    assert "the result has 6 frames but" in capsys.readouterr().err
