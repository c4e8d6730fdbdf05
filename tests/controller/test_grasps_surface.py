"""Surface sampling of the object primitives: points on the surface, unit outward normals, projection."""

import numpy as np
import pytest

from controller.grasps import ObjectSurface
from controller.world import OBJECTS, get_object


@pytest.mark.parametrize("name", sorted(OBJECTS))
def test_samples_lie_on_surface_with_unit_outward_normals(name):
    surface = ObjectSurface(get_object(name))
    s = surface.sample(500, np.random.default_rng(0))
    assert s.points.shape == (500, 3) and s.normals.shape == (500, 3)
    np.testing.assert_allclose(np.linalg.norm(s.normals, axis=1), 1.0, atol=1e-9)
    assert np.abs(surface.sdf(s.points)).max() < 1e-9
    # Outward: a step along the normal leaves the object (0.2 mm can hit a neighbour geom in a crease of a
    # tool), a step against it enters (away from thin features).
    eps = 2e-4
    assert np.all(surface.sdf(s.points + 1e-5 * s.normals) > 0)
    assert np.mean(surface.sdf(s.points + eps * s.normals) > 0) > 0.98
    thick = surface.sdf(s.points - 1e-3 * s.normals) < 0
    assert thick.mean() > 0.9
    assert np.all(surface.sdf(s.points[thick] - eps * s.normals[thick]) < 0)


def test_box_sampling_is_area_weighted():
    surface = ObjectSurface(get_object("long_box"))  # 12 x 4 x 4 cm: the four long faces hold 4 * 48 / 200 of the area
    s = surface.sample(20000, np.random.default_rng(1))
    on_end_faces = np.abs(np.abs(s.points[:, 0]) - 0.06) < 1e-12
    assert abs(on_end_faces.mean() - 2 * 16 / 224) < 0.01


def test_project_returns_closest_surface_point():
    surface = ObjectSurface(get_object("cube_large"))
    proj = surface.project(np.array([[0.1, 0.0, 0.0], [0.0, 0.01, 0.02], [0.05, 0.05, 0.0]]))
    np.testing.assert_allclose(proj.points[0], [0.035, 0, 0], atol=1e-12)
    np.testing.assert_allclose(proj.normals[0], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(proj.points[1], [0, 0.01, 0.035], atol=1e-12)  # from inside: nearest face
    np.testing.assert_allclose(proj.points[2], [0.035, 0.035, 0], atol=1e-12)  # edge region
    assert np.abs(surface.sdf(proj.points)).max() < 1e-12
