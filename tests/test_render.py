"""The GL renderer against the numpy reference, and the error model against its definition."""

from __future__ import annotations

import moderngl
import numpy as np
import pytest
import trimesh
from helpers import RENDER_CAMERA
from scipy.spatial.transform import Rotation

from tracker.likelihood.backends import make_renderer
from tracker.likelihood.render import (
    DepthRenderer,
    ErrorModel,
    OpenGLUnavailable,
    pixel_errors,
)
from tracker.model.body import BodyModel
from tracker.model.skeleton import DOFS
from tracker.model.skin import SkinnedMesh

CAMERA = RENDER_CAMERA
MODEL = ErrorModel(truncation_m=0.1)


def _test_mesh() -> SkinnedMesh:
    """A head rigid on bone 0 above a capsule whose weights blend from bone 1 to bone 2."""
    head = trimesh.creation.icosphere(subdivisions=2, radius=0.15)
    trunk = trimesh.creation.capsule(height=0.6, radius=0.12, count=[16, 16])
    nh, nt = len(head.vertices), len(trunk.vertices)
    t = np.clip((trunk.vertices[:, 2] + 0.3) / 0.6, 0.0, 1.0)
    indices = np.zeros((nh + nt, 4), np.int32)
    weights = np.zeros((nh + nt, 4), np.float32)
    weights[:nh, 0] = 1.0
    indices[nh:, :2] = (1, 2)
    weights[nh:, 0], weights[nh:, 1] = 1.0 - t, t
    return SkinnedMesh(
        rest_vertices=np.concatenate([head.vertices + (0.0, 0.0, 0.55), trunk.vertices]).astype(
            np.float32
        ),
        faces=np.concatenate([head.faces, trunk.faces + nh]).astype(np.int32),
        bone_indices=indices,
        bone_weights=weights,
    )


def _pose(rotation: Rotation, position: np.ndarray, bend: np.ndarray) -> np.ndarray:
    """Skinning matrices (3, 4, 4): the whole mesh placed, bone 2 bent about the rest origin."""
    placed = np.eye(4)
    placed[:3, :3] = rotation.as_matrix()
    placed[:3, 3] = position
    bent = np.eye(4)
    bent[:3, :3] = Rotation.from_rotvec(bend).as_matrix()
    return np.stack([placed, placed, placed @ bent])


def _poses(rng: np.random.Generator, n: int, around: np.ndarray | None = None) -> np.ndarray:
    """n poses 2-4 m in front of the camera, or small perturbations of the pose `around`."""
    out = []
    for _ in range(n):
        if around is None:
            rot = Rotation.random(random_state=rng)
            pos = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3), rng.uniform(2, 4)])
            out.append(_pose(rot, pos, rng.normal(0, 0.5, 3)))
        else:  # turn about the mesh's own origin, then shift
            centre = around[0, :3, 3]
            delta = np.eye(4)
            delta[:3, :3] = Rotation.from_rotvec(rng.normal(0, 0.05, 3)).as_matrix()
            delta[:3, 3] = centre - delta[:3, :3] @ centre + rng.normal(0, 0.02, 3)
            out.append(np.einsum("ij,bjk->bik", delta, around))
    return np.stack(out)


@pytest.fixture(scope="module")
def scene() -> dict:
    """Mesh, an observed subject (a pose rendered, with noise) and hypotheses around it."""
    rng = np.random.default_rng(7)
    mesh = _test_mesh()
    observed_pose = _pose(
        Rotation.from_euler("xyz", (80, 10, 30), degrees=True),
        (0.1, 0, 3.0),
        np.array([0.0, 0.4, 0.0]),
    )
    ref = make_renderer(CAMERA, MODEL, backend="ref")
    ref.set_mesh(mesh)
    observed = ref.render_depth(observed_pose[None])[0]
    observed = np.where(observed > 0, observed + rng.normal(0, 0.005, observed.shape), 0)
    near = _poses(rng, 5, around=observed_pose)
    poses = np.concatenate([observed_pose[None], near, _poses(rng, 4)])
    return {
        "mesh": mesh,
        "observed": observed.astype(np.float32),
        "poses": poses,
        "ref_depth": ref.render_depth(poses),
    }


def _renderer(
    scene: dict, backend: str, model: ErrorModel = MODEL, batch: int = 256
) -> DepthRenderer:
    r = make_renderer(CAMERA, model, backend=backend, batch=batch)
    r.set_mesh(scene["mesh"])
    r.set_observation(scene["observed"])
    return r


def _assert_same_depth(want: np.ndarray, got: np.ndarray, min_overlap: int) -> None:
    """Within 2 mm where both see the mesh; under 1% of its pixels seen by only one (edges).

    The GL renderer puts vertices on the rasteriser's 1/256-pixel grid (see render_gl), which
    moves the depth of a surface seen edge-on by up to ~1.3 mm at a pixel against exact
    positions; elsewhere the two agree to ~0.05 mm."""
    both = (want > 0) & (got > 0)
    assert both.sum() >= min_overlap
    assert np.abs(want - got)[both].max() < 2e-3
    assert np.median(np.abs(want - got)[both]) < 1e-4
    assert ((want > 0) ^ (got > 0)).sum() < 0.01 * ((want > 0) | (got > 0)).sum()


def test_gl_depth_matches_reference(scene: dict) -> None:
    with _renderer(scene, "gl", batch=4) as gl:
        depth = gl.render_depth(scene["poses"])
    for want, got in zip(scene["ref_depth"], depth, strict=True):
        _assert_same_depth(want, got, min_overlap=200)


def test_tiles_do_not_bleed_into_their_neighbours(scene: dict) -> None:
    """Meshes across each image corner, drawn as one 2 x 2 atlas, against the reference."""
    rng = np.random.default_rng(11)
    corners = [(1.2, 0.98), (-1.2, 0.98), (1.2, -0.98), (-1.2, -0.98)]  # at 3 m: BR, BL, TR, TL
    poses = np.stack(
        [
            _pose(Rotation.random(random_state=rng), np.array([x, y, 3.0]), np.zeros(3))
            for x, y in corners
        ]
    )
    want = _renderer(scene, "ref").render_depth(poses)
    with _renderer(scene, "gl", batch=4) as gl:
        got = gl.render_depth(poses)
    for ref, depth in zip(want, got, strict=True):
        assert (ref[0].any() or ref[-1].any()) and (ref[:, 0].any() or ref[:, -1].any())
        _assert_same_depth(ref, depth, min_overlap=100)


def test_error_sums_agree_across_backends_and_batch_sizes(scene: dict) -> None:
    ref = _renderer(scene, "ref").errors(scene["poses"])
    assert ref[0] < 0.2 * ref[6:].min()  # the observed pose itself scores best by far
    # Open side by side: each call must make its own GL context current.
    gls = [_renderer(scene, "gl", batch=batch) for batch in (1, 7, 300)]
    for gl in gls:
        np.testing.assert_allclose(gl.errors(scene["poses"]), ref, rtol=0.01)
    np.testing.assert_allclose(gls[1].errors_naive(scene["poses"]), ref, rtol=0.01)
    for gl in gls:
        gl.close()


def test_gl_errors_follow_the_error_model_definition(scene: dict) -> None:
    """The shader's sums equal `pixel_errors` of the GL renderer's own depth images."""
    for model in (MODEL, ErrorModel(truncation_m=0.05, window=2)):
        with _renderer(scene, "gl", model=model, batch=8) as gl:
            want = pixel_errors(gl.render_depth(scene["poses"]), scene["observed"], model)
            # float32 depth conversion in the shader: a few micrometres per pixel
            np.testing.assert_allclose(gl.errors(scene["poses"]), want.sum(axis=(1, 2)), rtol=1e-3)


def _direct_window_errors(rendered: np.ndarray, measured: np.ndarray, t: float, w: int) -> float:
    """ErrorModel's sum written out pixel by pixel, to check the vectorised definition."""
    h, wd = rendered.shape
    total = 0.0
    for v in range(h):
        for u in range(wd):
            zr, zm = rendered[v, u], measured[v, u]
            if zr > 0 and zm > 0:
                q = rendered[max(v - w, 0) : v + w + 1, max(u - w, 0) : u + w + 1]
                total += min(np.abs(q[q > 0] - zm).min(), t)
            elif zr > 0 or zm > 0:
                total += t
    return total


def test_window_error_matches_direct_computation(scene: dict) -> None:
    model = ErrorModel(truncation_m=0.05, window=2)
    rendered = scene["ref_depth"][:2].astype(np.float64)
    measured = scene["observed"].astype(np.float64)
    direct = [_direct_window_errors(r, measured, 0.05, 2) for r in rendered]
    vectorised = pixel_errors(rendered, measured, model).sum(axis=(1, 2))
    np.testing.assert_allclose(vectorised, direct, rtol=1e-9)
    per_pixel = pixel_errors(rendered, measured, ErrorModel(truncation_m=0.05))
    assert np.all(vectorised < per_pixel.sum(axis=(1, 2)))  # the window forgives near misses
    with _renderer(scene, "gl", model=model) as gl:
        np.testing.assert_allclose(gl.errors(scene["poses"][:2]), direct, rtol=0.01)


def test_off_screen_hypothesis_costs_every_subject_pixel(scene: dict) -> None:
    poses = scene["poses"][:2].copy()
    poses[0, :, 0, 3] += 50.0  # far to the side
    poses[1, :, 2, 3] -= 6.0  # behind the camera
    want = MODEL.truncation_m * np.count_nonzero(scene["observed"])
    for backend in ("gl", "ref"):
        with _renderer(scene, backend) as r:
            np.testing.assert_allclose(r.errors(poses), [want, want], rtol=1e-6)
            assert not r.render_depth(poses).any()


def test_plane_crossing_the_near_plane_is_clipped_alike() -> None:
    """The plane z = 0.12 + y, facing the camera: the near plane cuts off the top fifth."""
    corners = np.array([[-2, -2, -1.88], [2, -2, -1.88], [2, 2, 2.12], [-2, 2, 2.12]], np.float32)
    plane = SkinnedMesh(
        rest_vertices=corners,
        faces=np.array([[0, 3, 2], [0, 2, 1]], np.int32),  # counter-clockwise seen from z < 0
        bone_indices=np.zeros((4, 4), np.int32),
        bone_weights=np.tile(np.float32([1, 0, 0, 0]), (4, 1)),
    )
    depth = []
    for backend in ("ref", "gl"):
        with make_renderer(CAMERA, MODEL, backend=backend) as r:
            r.set_mesh(plane)
            depth.append(r.render_depth(np.eye(4)[None, None])[0])
    ref, got = depth
    assert 0.7 * ref.size < np.count_nonzero(ref) < 0.9 * ref.size
    assert ref[ref > 0].min() < 0.11
    _assert_same_depth(ref, got, min_overlap=int(0.7 * ref.size))


def test_missing_opengl_says_what_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    def no_egl(*args: object, **kwargs: object) -> None:
        raise Exception("eglGetDisplay failed")

    monkeypatch.setattr(moderngl, "create_standalone_context", no_egl)
    with pytest.raises(OpenGLUnavailable) as err:
        make_renderer(CAMERA, MODEL, backend="gl")
    assert "libegl1 libgl1 libgl1-mesa-dri" in str(err.value)
    assert 'backend="ref"' in str(err.value)


def test_wrong_inputs_are_rejected_with_the_expected_shape(scene: dict) -> None:
    with _renderer(scene, "gl", batch=2) as gl:
        with pytest.raises(ValueError, match=r"\(144, 176\)"):
            gl.set_observation(np.zeros((176, 144), np.float32))
        with pytest.raises(ValueError, match="B >= 3"):
            gl.errors(np.zeros((4, 2, 4, 4)))
    with pytest.raises(RuntimeError, match="set_observation"):
        r = make_renderer(CAMERA, MODEL, backend="ref")
        r.set_mesh(scene["mesh"])
        r.errors(scene["poses"][:1])


def test_real_body_mesh_renders_like_the_reference() -> None:
    """The tracker's own mesh (winding, blended weights) through both renderers."""
    body = BodyModel()
    rng = np.random.default_rng(3)
    joints = np.arange(body.n_dof) >= 3  # keep the pelvis at 2.5 m, bend everything else
    states = body.standing_state() + rng.normal(0, 0.15, (3, body.n_dof)) * joints
    matrices = body.skin_matrices(states)
    ref = make_renderer(CAMERA, MODEL, backend="ref")
    with make_renderer(CAMERA, MODEL, backend="gl", batch=2) as gl:
        for r in (gl, ref):
            r.set_mesh(body.tracking_mesh)
        want, got = ref.render_depth(matrices[:2]), gl.render_depth(matrices[:2])
        observed = ref.render_depth(matrices[2:])[0]
        for r in (gl, ref):
            r.set_observation(observed)
        np.testing.assert_allclose(gl.errors(matrices[:2]), ref.errors(matrices[:2]), rtol=0.01)
    for a, b in zip(want, got, strict=True):
        _assert_same_depth(a, b, min_overlap=1000)


@pytest.mark.parametrize("window", [0, 1])
def test_drawing_only_the_moving_parts_scores_like_the_whole_body(window: int) -> None:
    from tracker.model.skeleton import descendants, dof_index

    model = BodyModel()
    renderer = make_renderer(CAMERA, ErrorModel(truncation_m=0.1, window=window), "gl", batch=32)
    renderer.set_mesh(model.tracking_mesh)
    base = model.standing_state(position=(0.05, 0.1, 3.0), yaw=0.3)
    moved = base.copy()
    moved[dof_index("r_shoulder.rz")] += 0.8
    renderer.set_observation(renderer.render_depth(model.skin_matrices(moved[None]))[0])
    for name, parts in (("l_elbow.flex", descendants(6)), ("r_shoulder.rz", descendants(9)),
                        ("r_knee.flex", descendants(16)), ("root.x", descendants(0))):
        states = np.repeat(base[None], 24, axis=0)
        states[:, dof_index(name)] += np.linspace(-0.6, 0.6, 24) * (0.2 if name == "root.x" else 1.0)
        skin = model.skin_matrices(states)
        full = renderer.errors(skin)
        partial = renderer.errors_moving(skin, model.skin_matrices(base[None])[0], parts)
        # Equal but for pixel centres exactly on an edge, where tile offsets round differently.
        assert np.allclose(partial, full, rtol=2e-3, atol=0.11), name
        assert np.ptp(full) > 1.0  # the moves really change the scores
    # A full-body score afterwards is not affected by the still image of the last call.
    assert np.allclose(renderer.errors(skin), full)
    renderer.close()


def test_surfaces_hide_the_body_only_where_they_can() -> None:
    """Body-only pixels: behind or touching an occluder free, in front of it, beside the floor
    or where nothing was measured the full truncation; on the floor free only when touching."""
    model = ErrorModel(truncation_m=0.1, contact_m=0.05)
    rendered = np.array([[3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0]])
    measured = np.zeros_like(rendered)
    surface = np.array([[2.0, 3.03, 3.2, -3.02, -3.3, 1e-3, 0.0]])
    want = [[0.0, 0.0, 0.1, 0.0, 0.1, 0.0, 0.1]]
    np.testing.assert_allclose(pixel_errors(rendered, measured, model, surface), want)
    # a subject pixel is scored against the subject whatever the surface says
    measured[0, 0] = 3.05
    assert pixel_errors(rendered, measured, model, surface)[0, 0] == pytest.approx(0.05)


def test_gl_errors_with_surfaces_follow_the_definition(scene: dict) -> None:
    """Occluders, floor and unmeasured pixels around the observed subject: the shader's sums
    equal `pixel_errors` with the same surfaces, and hiding only ever lowers an error."""
    rng = np.random.default_rng(5)
    observed = scene["observed"]
    shape = observed.shape
    surface = np.where(rng.random(shape) < 0.5, rng.uniform(2.0, 4.0, shape),
                       -rng.uniform(2.0, 4.0, shape)).astype(np.float32)
    surface[rng.random(shape) < 0.2] = 1e-3
    surface[rng.random(shape) < 0.2] = 0.0
    model = ErrorModel(truncation_m=0.1, contact_m=0.3)
    with _renderer(scene, "gl", model=model, batch=8) as gl:
        plain = gl.errors(scene["poses"])
        gl.set_observation(observed, surface)
        hide = np.where(observed > 0, 0, surface)
        want = pixel_errors(gl.render_depth(scene["poses"]), observed, model, hide)
        got = gl.errors(scene["poses"])
    np.testing.assert_allclose(got, want.sum(axis=(1, 2)), rtol=1e-3)
    assert np.all(got <= plain + 1e-6) and np.any(got < plain - 1.0)
    ref = make_renderer(CAMERA, model, backend="ref")
    ref.set_mesh(scene["mesh"])
    ref.set_observation(observed, surface)
    np.testing.assert_allclose(ref.errors(scene["poses"]), got, rtol=0.01)


@pytest.mark.parametrize("window", [0, 2])
def test_cropped_tiles_score_like_whole_images(window: int) -> None:
    """Tiles holding only the region a batch can change give the whole-image sums: for limb
    and root moves, a body half out of view, and one whose feet cross the near plane."""
    from tracker.likelihood.gl import GLDepthRenderer
    from tracker.model.skeleton import descendants, dof_index

    model = BodyModel()
    error_model = ErrorModel(truncation_m=0.1, window=window)
    cropped = GLDepthRenderer(CAMERA, error_model, batch=16)
    whole = GLDepthRenderer(CAMERA, error_model, batch=16, crop=False)
    rng = np.random.default_rng(5)
    cases = [((0.05, 0.1, 3.0), 0.0, "l_elbow.flex"), ((0.05, 0.1, 3.0), 0.0, "root.x"),
             ((1.2, 0.0, 3.0), 0.0, "r_shoulder.rz"), ((0.0, 0.3, 0.5), 1.2, "l_knee.flex")]
    for r in (cropped, whole):
        r.set_mesh(model.tracking_mesh)
    for position, pitch, name in cases:
        base = model.standing_state(position=position, yaw=0.3)
        base[dof_index("root.pitch")] = pitch
        observed_state = base.copy()
        observed_state[6:] += rng.normal(0.0, 0.1, len(base) - 6)
        observed = whole.render_depth(model.skin_matrices(observed_state[None]))[0]
        for r in (cropped, whole):
            r.set_observation(observed)
        states = np.repeat(base[None], 40, axis=0)  # more than a batch: several atlas fills
        states[:, dof_index(name)] += np.linspace(-0.5, 0.5, 40) * (0.2 if name == "root.x" else 1.0)
        skin = model.skin_matrices(states)
        parts = descendants(DOFS[dof_index(name)].part)
        base_skin = model.skin_matrices(base[None])[0]
        want = whole.errors(skin)
        assert np.ptp(want) > 0.5, name
        # Equal but for pixel centres exactly on an edge (one pixel: up to the truncation).
        np.testing.assert_allclose(cropped.errors(skin), want, rtol=1e-4, atol=0.11, err_msg=name)
        np.testing.assert_allclose(cropped.errors_moving(skin, base_skin, parts), want,
                                   rtol=2e-3, atol=0.11, err_msg=name)
    region = cropped.region(model.skin_matrices(model.standing_state((0.0, 0.0, 3.0))[None]))
    assert 0 < region.w * region.h < 0.5 * CAMERA.width * CAMERA.height  # a real crop
    cropped.close()
    whole.close()


def test_a_new_observation_rescores_the_still_parts() -> None:
    """The still parts' error outside a batch's region is kept between the batches of one
    still image; a new frame's observation must replace it though the pose stays."""
    from tracker.likelihood.gl import GLDepthRenderer
    from tracker.model.skeleton import descendants, dof_index

    model = BodyModel()
    base = model.standing_state((0.0, 0.0, 3.0))
    states = np.repeat(base[None], 6, axis=0)
    states[:, dof_index("l_elbow.flex")] += np.linspace(0.1, 0.6, 6)
    skin, base_skin = model.skin_matrices(states), model.skin_matrices(base[None])[0]
    parts = descendants(DOFS[dof_index("l_elbow.flex")].part)
    with GLDepthRenderer(CAMERA, MODEL, batch=16) as r, GLDepthRenderer(CAMERA, MODEL, batch=16) as whole:
        for renderer in (r, whole):
            renderer.set_mesh(model.tracking_mesh)
        for shift in (0.0, 0.3):  # the second view has the legs elsewhere: outside the arm's region
            seen = base.copy()
            seen[dof_index("l_hip.rx")] += shift
            observed = whole.render_depth(model.skin_matrices(seen[None]))[0]
            for renderer in (r, whole):
                renderer.set_observation(observed)
            want = whole.errors(skin)
            np.testing.assert_allclose(r.errors_moving(skin, base_skin, parts), want, rtol=1e-4, atol=0.11)


def test_moving_parts_out_of_view_score_like_the_whole_body() -> None:
    """A body at the image's edge with an arm outside it: the arm's region is empty, and all
    of the error is the still parts'."""
    from tracker.likelihood.gl import GLDepthRenderer
    from tracker.model.skeleton import descendants, dof_index

    model = BodyModel()
    empty = 0
    with GLDepthRenderer(CAMERA, MODEL, batch=16) as r, GLDepthRenderer(CAMERA, MODEL, batch=16) as whole:
        for renderer in (r, whole):
            renderer.set_mesh(model.tracking_mesh)
        for x in (1.3, -1.3):
            base = model.standing_state((x, 0.0, 3.0))
            observed = whole.render_depth(model.skin_matrices(base[None]))[0]
            for renderer in (r, whole):
                renderer.set_observation(observed)
            for name in ("l_elbow.flex", "r_elbow.flex"):
                states = np.repeat(base[None], 4, axis=0)
                states[:, dof_index(name)] += np.linspace(0.1, 0.4, 4)
                skin, parts = model.skin_matrices(states), descendants(DOFS[dof_index(name)].part)
                empty += r.region(skin, parts).empty
                got = r.errors_moving(skin, model.skin_matrices(base[None])[0], parts)
                np.testing.assert_allclose(got, whole.errors(skin), rtol=1e-4, atol=0.11, err_msg=name)
    assert empty >= 2  # one forearm out of view on each side


@pytest.mark.parametrize("crop", [False, True])
def test_a_pose_scores_the_same_in_every_tile(crop: bool) -> None:
    """Where a hypothesis lands in the atlas must not change its score: before vertices were
    put on a fixed sub-pixel grid, one tile in six or so gained or lost a silhouette pixel
    (a whole truncated error, 5 nats at the default scale) from rounding alone."""
    body = BodyModel()
    camera = RENDER_CAMERA
    for distance in (2.2, 3.0):
        m = body.skin_matrices(np.repeat(body.standing_state((0.0, 0.0, distance))[None], 40, axis=0))
        with make_renderer(camera, MODEL, "gl", batch=256, crop=crop) as r:
            r.set_mesh(body.tracking_mesh)
            r.set_observation(r.render_depth(m[:1])[0])
            errors = r.errors(m)
        # Depth quantisation leaves ~0.003 m between tiles; one pixel would add 0.1.
        assert np.ptp(errors) < 0.01, (distance, np.round(errors, 3))
