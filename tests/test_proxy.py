"""The solver's proxy of the body: capsules that lie on the mesh the renderer draws."""

from __future__ import annotations

import numpy as np
import pytest

from tracker.model.body import BodyModel
from tracker.model.proxy import capsule_distances
from tracker.model.shape import BodyShape
from tracker.model.skeleton import dof_index
from tracker.model.skin import skin_vertices


def test_a_capsules_distance_is_the_gap_to_its_axis_less_the_radius() -> None:
    ends = np.array([[[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]]])
    radii = np.array([[0.05, 0.15]])
    points = np.array([[0.2, 0.5, 0.0], [0.0, 1.3, 0.0], [0.0, 0.5, 0.05], [0.0, -0.25, 0.0]])
    d = capsule_distances(points, ends, radii)[:, 0]
    np.testing.assert_allclose(d, [0.2 - 0.10, 0.3 - 0.15, 0.05 - 0.10, 0.25 - 0.05])


@pytest.mark.parametrize("shape", [BodyShape(), BodyShape.for_height(1.55).with_limbs(arm_factor=1.08)],
                         ids=["default", "short, long arms"])
def test_the_proxy_lies_on_the_tracking_mesh_in_any_pose(shape: BodyShape) -> None:
    model = BodyModel(shape)
    proxy = model.proxy
    assert sorted(proxy.parts.tolist()) == list(range(model.n_parts))  # one capsule per part
    state = model.standing_state()
    state[dof_index("l_elbow.flex")] = 1.4
    state[dof_index("r_shoulder.rx")] = -0.9
    state[dof_index("l_knee.flex")] = 0.8
    skin = model.skin_matrices(state[None])[0]
    mesh = model.tracking_mesh
    d, nearest = proxy.distances(skin_vertices(mesh, skin), skin)
    assert np.abs(d).mean() < 0.012 and np.percentile(np.abs(d), 95) < 0.035
    own = mesh.bone_indices[np.arange(mesh.n_vertices), np.argmax(mesh.bone_weights, axis=1)]
    assert np.mean(proxy.parts[nearest] == own) > 0.9
    # Posed rigidly with its part: the ends move as points attached to that part do.
    np.testing.assert_allclose(
        proxy.posed_ends(skin).reshape(-1, 3),
        model.points_on_parts(state[None], np.repeat(proxy.parts, 2), proxy.ends.reshape(-1, 3))[0],
        atol=1e-9,
    )


def test_the_proxy_is_made_once_per_body() -> None:
    model = BodyModel()
    assert model.proxy is model.proxy
