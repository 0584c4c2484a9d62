"""The 3-D scene layers: nodes made once per recording, updated per frame from a FrameResult.

Everything sits under one `/world` frame whose rotation turns the camera frame (x right, y down,
z forward) upright in the viewer (z up), so every layer is drawn in camera coordinates, exactly
as the tracker reports them. Nodes are created once and then only their arrays and poses are
assigned: creating nodes is what costs, and viser collapses repeated updates of one property.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import trimesh
import viser
from scipy.spatial.transform import Rotation

from app import colours
from app.session import Stored
from tracker.io.recording import Frame, Intrinsics
from tracker.model.body import BodyModel
from tracker.model.shape import BodyShape
from tracker.model.skin import SkinnedMesh
from tracker.observe.preprocess import SUBJECT
from tracker.result import FrameResult

# Bones of the contract's joint vocabulary, as index pairs, for drawing skeletons.
BONES = np.array(
    [(0, 1), (1, 2), (2, 3), (1, 4), (4, 5), (5, 6), (1, 7), (7, 8), (8, 9),
     (3, 10), (10, 11), (11, 12), (3, 13), (13, 14), (14, 15)]
)  # fmt: skip
# Camera frame (y down, z forward) -> viewer frame (z up): a -90 degree turn about x.
CAMERA_TO_VIEW = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
WORLD_WXYZ = (np.sqrt(0.5), -np.sqrt(0.5), 0.0, 0.0)

LAYERS = (
    "point cloud", "body mesh", "skeleton", "ground truth", "hypotheses", "detections", "camera and floor",
)  # fmt: skip
COLOUR_MODES = ("depth", "residual", "segmentation")

_SPHERE = trimesh.creation.icosphere(subdivisions=1)
_CYLINDER = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=8)  # unit, along z
_EMPTY_Q = np.zeros((0, 4), np.float32)
_EMPTY_P = np.zeros((0, 3), np.float32)


@dataclass(frozen=True)
class DrawOptions:
    """What the layers show; changing any of it means a redraw."""

    visible: Mapping[str, bool]
    colour_mode: str = "depth"
    n_hypotheses: int = 16
    mesh_opacity: float = 1.0  # below 1 the skeleton and hypotheses show through the body
    cloud_stride: int = 1


@dataclass(frozen=True)
class Detection:
    """One head/hand/foot detection as the layer draws it."""

    label: str
    position: np.ndarray  # (3,) camera frame, metres
    score: float
    status: str  # "accepted", "pruned", "rejected", "ignored" or "detected" (not judged)


def detections_of(result: FrameResult) -> list[Detection]:
    """A result's detections with what association made of each; "detected" for those it did not
    judge (evidence off)."""
    d = result.diagnostics
    judged = [(o.detection, o.status) for o in d.outcomes] or [(det, "detected") for det in d.detections]
    return [Detection(det.label, np.asarray(det.position, np.float32), float(det.score), status)
            for det, status in judged]  # fmt: skip


DETECTION_RADIUS = {"accepted": 0.06, "detected": 0.05, "pruned": 0.045, "rejected": 0.035, "ignored": 0.03}
DETECTION_OPACITY = {"accepted": 1.0, "detected": 0.8, "pruned": 0.55, "rejected": 0.25, "ignored": 0.15}


def detection_radii(dets: Sequence[Detection]) -> list[float]:
    """The sphere radius of each detection: what association made of it, shown by size."""
    return [DETECTION_RADIUS.get(d.status, 0.035) for d in dets]


@dataclass(frozen=True)
class LabelGroup:
    """One label for detections close together: their lines, where it sits (camera frame, on the
    top of the highest sphere) and which corner of the text sits there."""

    text: str
    position: np.ndarray
    anchor: str


LABEL_MERGE_M = 0.2  # detections closer than this share one label


def label_groups(dets: Sequence[Detection], radii: Sequence[float]) -> list[LabelGroup]:
    """Labels for `dets` (spheres of `radii`) that cannot overlap into unreadable text: detections
    within LABEL_MERGE_M of each other share one label, a line each (best score first), and labels
    left of the middle grow to the left, the others to the right."""
    groups: list[list[int]] = []
    for i in np.argsort([-d.score for d in dets], kind="stable"):
        near = [g for g in groups if min(np.linalg.norm(dets[i].position - dets[j].position) for j in g)
                < LABEL_MERGE_M]  # fmt: skip
        if near:
            near[0].append(int(i))
        else:
            groups.append([int(i)])
    middle = float(np.median([d.position[0] for d in dets])) if dets else 0.0
    out = []
    for g in groups:
        top = min(g, key=lambda j: dets[j].position[1] - radii[j])  # camera y points down
        x = float(np.mean([dets[j].position[0] for j in g]))
        anchor = "bottom-center" if len(groups) == 1 else ("bottom-right" if x < middle else "bottom-left")
        text = "\n".join(f"{dets[j].label} {dets[j].score:.2f} {dets[j].status}" for j in g)
        position = dets[top].position - np.float32([0.0, radii[top] + 0.01, 0.0])
        out.append(LabelGroup(text, position.astype(np.float32), anchor))
    return out


def to_view(points_camera: np.ndarray) -> np.ndarray:
    """Camera-frame points -> the viewer's frame (for placing the viewer's own camera)."""
    return np.asarray(points_camera, np.float64) @ CAMERA_TO_VIEW.T


def quaternions_z_to(directions: np.ndarray) -> np.ndarray:
    """(N, 3) unit vectors -> (N, 4) wxyz turning +z onto each (the cylinders' axis)."""
    d = np.asarray(directions, np.float64)
    q = np.stack([1.0 + d[:, 2], -d[:, 1], d[:, 0], np.zeros(len(d))], axis=1)
    flipped = q[:, 0] < 1e-9  # pointing along -z: any half turn about a horizontal axis
    q[flipped] = (0.0, 1.0, 0.0, 0.0)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def matrices_to_wxyz(rotations: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations -> (N, 4) wxyz quaternions."""
    xyzw = Rotation.from_matrix(rotations).as_quat()
    return np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)


def skeleton_segments(joints: np.ndarray) -> np.ndarray:
    """(..., 16, 3) joints -> (..., 15, 2, 3) bone segments."""
    return np.stack([joints[..., BONES[:, 0], :], joints[..., BONES[:, 1], :]], axis=-2)


def capsule_instances(segments: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, 2, 3) segments -> unit-cylinder instance positions, wxyz and per-axis scales."""
    a, b = segments[:, 0].astype(np.float64), segments[:, 1].astype(np.float64)
    delta = b - a
    length = np.linalg.norm(delta, axis=1)
    direction = delta / np.maximum(length, 1e-9)[:, None]
    scales = np.stack([np.full_like(length, radius), np.full_like(length, radius), length], axis=1)
    return (a + b) / 2, quaternions_z_to(direction), scales


class MeshCache:
    """Display meshes per body shape. The fine mesh takes many seconds to build, so the coarse
    tracking mesh stands in while a background thread builds it; `version` counts finished builds
    so that a paused view knows to redraw."""

    def __init__(self, fine: bool) -> None:
        self.fine = fine
        self.version = 0
        self._lock = threading.Lock()
        self._coarse: dict[BodyShape, SkinnedMesh] = {}
        self._ready: dict[BodyShape, SkinnedMesh] = {}

    def get(self, shape: BodyShape) -> tuple[SkinnedMesh, bool]:
        """The best mesh available now for `shape` and whether it is the final one."""
        with self._lock:
            if shape in self._ready:
                return self._ready[shape], True
            coarse = self._coarse.get(shape)
        if coarse is None:
            model = BodyModel(shape)
            coarse = model.tracking_mesh
            with self._lock:
                self._coarse[shape] = coarse
            if self.fine:
                builder = threading.Thread(target=self._build, args=(shape, model), name="display-mesh")
                builder.daemon = True
                builder.start()
        return coarse, not self.fine

    def _build(self, shape: BodyShape, model: BodyModel) -> None:
        mesh = model.display_mesh
        with self._lock:
            self._ready[shape] = mesh
            self.version += 1


class SceneLayers:
    """The scene nodes of one recording and how a frame updates them.

    Only one thread may call `draw` at a time (the debugger's playback thread does).
    """

    def __init__(self, server: viser.ViserServer, intrinsics: Intrinsics, meshes: MeshCache) -> None:
        self.server = server
        self.meshes = meshes
        scene = server.scene
        self._models: dict[BodyShape, BodyModel] = {}
        self._visible: dict[str, bool] = {}
        self.world = scene.add_frame("/world", wxyz=WORLD_WXYZ, show_axes=False)
        self.cloud = scene.add_frame("/world/cloud", show_axes=False)
        palette = colours.depth_palette()
        self.cloud_levels = [
            scene.add_point_cloud(f"/world/cloud/{k}", _EMPTY_P, palette[min(k, len(palette) - 1)],
                                  point_size=0.007, precision="float32", point_shape="square", visible=False)
            for k in range(colours.CLOUD_LEVELS + 1)
        ]  # fmt: skip
        self._palette = "depth"
        self._mesh_key: tuple[BodyShape, int] | None = None
        self.mesh: viser.MeshSkinnedHandle = self._add_mesh(BodyShape(), visible=False)
        self.joints = scene.add_batched_meshes_simple(
            "/world/skeleton/joints", _SPHERE.vertices, _SPHERE.faces, _EMPTY_Q, _EMPTY_P,
            batched_colors=(250, 250, 250), lod="off",
        )  # fmt: skip
        self.bones = scene.add_line_segments(
            "/world/skeleton/bones", np.zeros((1, 2, 3)), (255, 255, 255), thickness=0.012, visible=False
        )
        self.truth_joints = scene.add_batched_meshes_simple(
            "/world/truth/joints", _SPHERE.vertices, _SPHERE.faces, _EMPTY_Q, _EMPTY_P, lod="off"
        )
        self.truth_bones = scene.add_line_segments(
            "/world/truth/bones", np.zeros((1, 2, 3)), (40, 200, 80), thickness=0.008, visible=False
        )
        self.hypotheses = scene.add_batched_meshes_simple(
            "/world/hypotheses", _CYLINDER.vertices, _CYLINDER.faces, _EMPTY_Q, _EMPTY_P,
            opacity=0.5, lod="off", cast_shadow=False, receive_shadow=False,
        )  # fmt: skip
        self.detections = scene.add_batched_meshes_simple(
            "/world/detections", _SPHERE.vertices, _SPHERE.faces, _EMPTY_Q, _EMPTY_P, lod="off"
        )
        self._labels: list[viser.LabelHandle] = []
        vfov = 2.0 * np.arctan2(intrinsics.height / 2.0, intrinsics.fy)
        self.frustum = scene.add_camera_frustum(
            "/world/camera", fov=float(vfov), aspect=intrinsics.width / intrinsics.height, scale=0.25,
            color=(60, 60, 60),
        )  # fmt: skip
        self.floor = scene.add_grid(
            "/world/floor", width=6.0, height=6.0, cell_size=0.5, section_size=1.0, plane_opacity=0.15,
            plane_color=(180, 200, 180), visible=False,
        )  # fmt: skip

    def remove(self) -> None:
        """Take this recording's nodes out of the scene."""
        self.world.remove()

    # --- per frame ----------------------------------------------------------------------

    def draw(self, frame: Frame, stored: Stored | None, options: DrawOptions) -> None:
        """Update every layer to `frame` and its stored result (None: not tracked yet)."""
        result = None if stored is None else stored.result
        on = options.visible
        estimate = result is not None and result.has_estimate
        if on["point cloud"]:
            self._draw_cloud(frame, stored, options)
        self._show(self.cloud, on["point cloud"])

        if estimate and on["body mesh"]:
            self._draw_mesh(result, None if options.mesh_opacity >= 0.999 else options.mesh_opacity)
        self._show(self.mesh, estimate and on["body mesh"])

        if estimate and on["skeleton"]:  # the shown (smoothed) joints; green trusted, red a guess
            self._set_spheres(self.joints, stored.joints, 0.03,
                              colours.confidence_colours(result.estimate.joint_confidence))
            self.bones.points = skeleton_segments(stored.joints).astype(np.float32)
        self._show(self.joints, estimate and on["skeleton"])
        self._show(self.bones, estimate and on["skeleton"])

        truth = frame.gt_joints is not None and bool(np.isfinite(frame.gt_joints).any())
        if truth and on["ground truth"]:
            self._draw_truth(frame.gt_joints, stored.joints if estimate else None)
        self._show(self.truth_joints, truth and on["ground truth"])
        self._show(self.truth_bones, truth and on["ground truth"])

        n_hyp = 0
        if estimate and on["hypotheses"]:
            n_hyp = self._draw_hypotheses(result, options.n_hypotheses)
        self._show(self.hypotheses, n_hyp > 0)

        self._draw_detections(detections_of(result) if result is not None else [], on["detections"])

        pre = None if result is None else result.diagnostics.preprocessed
        floor = None if pre is None else pre.floor_plane
        if floor is not None and on["camera and floor"]:
            self._place_floor(floor, pre.centroid)
        self._show(self.floor, floor is not None and on["camera and floor"])
        self._show(self.frustum, on["camera and floor"])

    def _show(self, handle: viser.SceneNodeHandle, visible: bool) -> None:
        """Set a node's visibility, sending nothing when it does not change."""
        if self._visible.get(handle.name) != visible:
            handle.visible = visible
            self._visible[handle.name] = visible

    def _model(self, shape: BodyShape) -> BodyModel:
        if shape not in self._models:
            self._models[shape] = BodyModel(shape)
        return self._models[shape]

    def _draw_cloud(self, frame: Frame, stored: Stored | None, options: DrawOptions) -> None:
        """The depth points, one point cloud per colour level (colours.levels says why)."""
        result = None if stored is None else stored.result
        s = options.cloud_stride
        depth = frame.depth[::s, ::s]
        mask = depth > 0
        points = frame.intrinsics.backproject(frame.depth)[::s, ::s][mask].astype(np.float32)
        mode = options.colour_mode if result is not None else "depth"
        if mode == "residual" and result.diagnostics.residual is None:
            mode = "depth"
        if mode == "residual":
            full = colours.resize_nearest(result.diagnostics.residual, frame.depth.shape)[::s, ::s]
            t = stored.params.likelihood.truncation_m
            level, palette = colours.levels(full[mask], -t, t), colours.residual_palette()
        elif mode == "segmentation":  # the labels are at the working resolution
            labels = colours.resize_nearest(result.diagnostics.preprocessed.labels, frame.depth.shape)
            level, palette = labels[::s, ::s][mask].astype(np.int16), colours.LABEL_COLOURS[:SUBJECT + 1]
        else:
            level, palette = colours.levels(depth[mask], 0.5, 5.0), colours.depth_palette()
        if self._palette != mode:  # colours only when the map changes
            self._palette = mode
            for handle, colour in zip(self.cloud_levels, palette, strict=False):
                handle.colors = colour
        counts = np.bincount(level, minlength=len(self.cloud_levels))
        parts = np.split(points[np.argsort(level, kind="stable")], np.cumsum(counts)[:-1])
        for k, (handle, part) in enumerate(zip(self.cloud_levels, parts, strict=True)):
            shown = k < len(palette) and len(part) > 0
            if shown:
                handle.points = part
            self._show(handle, shown)

    def _add_mesh(self, shape: BodyShape, visible: bool) -> viser.MeshSkinnedHandle:
        mesh, final = self.meshes.get(shape)
        self._mesh_key = (shape, mesh.n_vertices)
        origins = self._model(shape).skeleton.joint_origins
        weights = np.zeros((mesh.n_vertices, len(origins)), np.float32)
        np.add.at(weights, (np.arange(mesh.n_vertices)[:, None], mesh.bone_indices), mesh.bone_weights)
        handle = self.server.scene.add_mesh_skinned(
            "/world/body/mesh", mesh.rest_vertices, mesh.faces,
            bone_wxyzs=np.tile([1.0, 0.0, 0.0, 0.0], (len(origins), 1)), bone_positions=origins,
            skin_weights=weights, color=(120, 170, 230), visible=visible, flat_shading=not final,
        )  # fmt: skip
        self._visible[handle.name] = visible
        return handle

    def _draw_mesh(self, result: FrameResult, opacity: float | None) -> None:
        """The display mesh skinned by the estimate's part transforms (its body, its pose)."""
        shape, world = result.estimate.body_shape, result.estimate.part_transforms
        mesh, _ = self.meshes.get(shape)
        if self._mesh_key != (shape, mesh.n_vertices):
            self.mesh.remove()
            self.mesh = self._add_mesh(shape, visible=True)
        if self.mesh.opacity != opacity:
            self.mesh.opacity = opacity
        wxyz = matrices_to_wxyz(world[:, :3, :3])
        for bone, q, p in zip(self.mesh.bones, wxyz, world[:, :3, 3], strict=True):
            bone.wxyz = q
            bone.position = p

    @staticmethod
    def _set_spheres(handle: viser.BatchedMeshHandle, centres: np.ndarray, radius: float | np.ndarray,
                     colour: Sequence[int] | np.ndarray, opacities: np.ndarray | None = None) -> None:
        ok = np.isfinite(centres).all(axis=1)
        n = int(ok.sum())
        handle.batched_positions = centres[ok].astype(np.float32)
        if len(handle.batched_wxyzs) != n:  # unturned spheres: only their number changes
            handle.batched_wxyzs = np.tile(np.array([1.0, 0.0, 0.0, 0.0], np.float32), (n, 1))
        scale = np.broadcast_to(np.asarray(radius, np.float32), (len(centres),))[ok]
        scales = np.repeat(scale[:, None], 3, axis=1)
        if not np.array_equal(handle.batched_scales, scales):  # every message a frame saves counts
            handle.batched_scales = scales
        colour = np.asarray(colour, np.uint8)
        handle.batched_colors = colour[ok] if colour.ndim == 2 else np.tile(colour, (n, 1))
        if opacities is not None:
            handle.batched_opacities = opacities[ok].astype(np.float32)

    def _draw_truth(self, gt: np.ndarray, estimate: np.ndarray | None) -> None:
        if estimate is None:
            colour = np.tile(np.uint8([40, 200, 80]), (len(gt), 1))
        else:
            colour = colours.error_colours(np.linalg.norm(estimate - gt, axis=1))
        self._set_spheres(self.truth_joints, gt, 0.025, colour)
        seg = skeleton_segments(gt)
        ok = np.isfinite(seg).all(axis=(1, 2))
        if ok.any():
            self.truth_bones.points = seg[ok].astype(np.float32)

    def _draw_hypotheses(self, result: FrameResult, k: int) -> int:
        """The best k hypotheses, as the tracker posed them, as capsule skeletons coloured by
        score, in one batched node."""
        hyp = result.diagnostics.hypotheses
        k = min(k, len(hyp))
        if k == 0:
            return 0
        seg = skeleton_segments(hyp.joints[:k]).reshape(-1, 2, 3)
        positions, wxyz, scales = capsule_instances(seg, 0.012)
        per_hyp = colours.score_colours(hyp.scores[:k])
        fade = np.linspace(1.0, 0.35, k, dtype=np.float32)  # best first: most opaque
        h = self.hypotheses
        h.batched_positions = positions.astype(np.float32)
        h.batched_wxyzs = wxyz.astype(np.float32)
        h.batched_scales = scales.astype(np.float32)
        h.batched_colors = np.repeat(per_hyp, len(BONES), axis=0)
        h.batched_opacities = np.repeat(fade, len(BONES))
        return k

    def _draw_detections(self, dets: list[Detection], show: bool) -> None:
        """Spheres coloured by class; accepted big and opaque, pruned fainter, rejected faint and small."""
        alpha = DETECTION_OPACITY
        if show and dets:
            self._set_spheres(
                self.detections, np.array([d.position for d in dets]),
                np.array(detection_radii(dets)),
                np.array([colours.CLASS_COLOURS.get(d.label, (160, 160, 160)) for d in dets]),
                np.array([alpha.get(d.status, 0.25) for d in dets]),
            )  # fmt: skip
        self._show(self.detections, show and bool(dets))
        groups = label_groups(dets, detection_radii(dets)) if show else []
        while len(self._labels) < len(groups):
            self._labels.append(self.server.scene.add_label(
                f"/world/detections/labels/{len(self._labels)}", "", font_screen_scale=0.8,
                anchor="bottom-center", visible=False,
            ))  # fmt: skip
        for i, label in enumerate(self._labels):
            if i < len(groups):
                group = groups[i]
                if label.text != group.text:
                    label.text = group.text
                if label.anchor != group.anchor:
                    label.anchor = group.anchor
                label.position = tuple(float(v) for v in group.position)
            self._show(label, i < len(groups))

    def _place_floor(self, plane: np.ndarray, near: np.ndarray | None) -> None:
        """Lay the grid in the floor plane, centred below the subject (or ahead of the camera)."""
        n, d = plane[:3].astype(np.float64), float(plane[3])
        p = np.array([0.0, 0.0, 3.0]) if near is None else np.asarray(near, np.float64)
        foot = p - (n @ p + d) * n
        self.floor.position = tuple(foot)
        self.floor.wxyz = tuple(quaternions_z_to(n[None])[0])
