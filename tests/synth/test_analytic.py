import numpy as np

from uni6d.synth.analytic import AnalyticScene, Cylinder, Sphere, default_scene, punch_holes, render_scene

K = np.array([[100.0, 0.0, 31.5], [0.0, 100.0, 23.5], [0.0, 0.0, 1.0]])


def test_sphere_on_axis_depth_and_normal_are_exact():
    # principal ray (u, v) = (31.5, 23.5) is not a pixel centre; use a sphere centred on pixel (31, 23)
    centre = np.array([(31 - 31.5) / 100 * 1.0, (23 - 23.5) / 100 * 1.0, 1.0])
    scene = AnalyticScene(
        K=K,
        height=48,
        width=64,
        plane_point=(0, 0, 3.0),
        plane_normal=(0, 0, -1),
        objects=(Sphere(tuple(centre), 0.1),),
    )
    r = render_scene(scene)
    # the ray through pixel (31, 23) passes through the centre: hits at distance |c| - 0.1 along it
    d = np.array([(31 - 31.5) / 100, (23 - 23.5) / 100, 1.0])
    z_expected = (np.linalg.norm(centre) - 0.1) / np.linalg.norm(d)
    assert abs(r.depth_m[23, 31] - z_expected) < 1e-6
    np.testing.assert_allclose(r.normals[23, 31], -d / np.linalg.norm(d), atol=1e-6)
    assert r.labels[23, 31] == 1 and r.labels[0, 0] == 0
    assert abs(r.depth_m[0, 0] - 3.0) < 1e-6  # the plane z = 3
    np.testing.assert_allclose(r.normals[0, 0], [0, 0, -1])


def test_cylinder_pose_and_normals_unit():
    cyl = Cylinder(base=(0.0, 0.1, 1.0), axis=(0.0, -1.0, 0.0), radius=0.05, height=0.2)
    R, t = cyl.pose()
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R[:, 2], [0, -1, 0])
    np.testing.assert_allclose(t, [0.0, 0.1 - 0.1, 1.0])
    scene = AnalyticScene(K=K, height=48, width=64, plane_point=(0, 0, 3.0), plane_normal=(0, 0, -1), objects=(cyl,))
    r = render_scene(scene)
    hit = r.depth_m > 0
    np.testing.assert_allclose(np.linalg.norm(r.normals[hit], axis=-1), 1.0, atol=1e-6)
    # the front of the can at the principal column is at z = 1 - radius
    assert abs(r.depth_m[20, 31] - (1.0 - np.sqrt(0.05**2 - ((31 - 31.5) / 100 * r.depth_m[20, 31]) ** 2))) < 1e-5


def test_punch_holes_only_removes_depth():
    r = render_scene(default_scene(60, 80))
    holed = punch_holes(r.depth_m, r.labels, seed=1)
    removed = (holed == 0) & (r.depth_m > 0)
    assert 0.005 < removed.mean() < 0.5
    np.testing.assert_array_equal(holed[holed > 0], r.depth_m[holed > 0])
    np.testing.assert_array_equal(punch_holes(r.depth_m, r.labels, seed=1), holed)
