"""Embree ray casting (toolkit.raycast): z-depth of analytic surfaces at known poses."""
import numpy as np
import pytest
import trimesh

from toolkit.raycast import MeshScene, camera_rays, render_depth
from toolkit.render import Scene, TexturedMesh, render_view

K = np.array([[120.0, 0, 63.5], [0, 110.0, 47.5], [0, 0, 1]])
SIZE = (96, 128)


def pose_from(R: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """World-to-camera pose of a camera with rotation R (world-to-camera) at `centre`."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ centre
    return T


def rot(axis, deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    a = np.radians(deg)
    Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * Kx + (1 - np.cos(a)) * Kx @ Kx


POSES = [pose_from(np.eye(3), np.zeros(3)),
         pose_from(rot([0, 1, 0], 20) @ rot([1, 0, 0], -10), np.array([0.3, -0.2, -0.5])),
         pose_from(rot([1, 1, 0.3], 15), np.array([-0.4, 0.1, 0.2]))]


def analytic_plane_depth(pose, n, c):
    """z-depth of the plane n·X = c through every pixel (camera z of the ray = 1)."""
    origin, dirs = camera_rays(K, pose, SIZE)
    t = (c - n @ origin) / (dirs @ n)
    return t.reshape(SIZE)


@pytest.mark.parametrize("pose", POSES)
def test_plane_depth_matches_analytic(pose):
    n = np.array([0.1, -0.2, 1.0])
    n /= np.linalg.norm(n)
    c = 4.0
    # a large quad in the plane n·X = c
    u = np.cross(n, [0, 1, 0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    corners = np.array([c * n + 50 * (a * u + b * v) for a, b in [(-1, -1), (1, -1), (1, 1), (-1, 1)]])
    scene = MeshScene(corners, np.array([[0, 1, 2], [0, 2, 3]]))
    depth = render_depth(scene, K, pose, SIZE)
    expect = analytic_plane_depth(pose, n, c)
    assert (depth > 0).all()
    np.testing.assert_allclose(depth, expect, rtol=1e-4)
    # the renderer reports the same depth from the same rays
    tex = np.full((4, 4, 3), 128, np.uint8)
    _, d2 = render_view(Scene([TexturedMesh(corners, [[0, 1, 2], [0, 2, 3]], np.zeros((4, 2)), tex)]),
                        K, pose, SIZE)
    np.testing.assert_allclose(d2, expect, rtol=1e-4)


@pytest.mark.parametrize("pose", POSES)
def test_sphere_depth_matches_analytic(pose):
    centre, radius = np.array([0.2, -0.1, 4.0]), 1.0
    # icosphere vertices lie on the sphere; at 6 subdivisions the chord error is ~5e-5 r
    ico = trimesh.creation.icosphere(subdivisions=6, radius=radius)
    scene = MeshScene(ico.vertices + centre, ico.faces)
    depth = render_depth(scene, K, pose, SIZE)

    origin, dirs = camera_rays(K, pose, SIZE)
    oc = origin - centre
    a = np.einsum("ij,ij->i", dirs, dirs)
    b = 2 * dirs @ oc
    cc = oc @ oc - radius ** 2
    disc = b * b - 4 * a * cc
    t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    hit = disc > 0
    # away from the silhouette (grazing rays see the tessellation), compare depth
    cos_inc = np.sqrt(np.maximum(disc, 0)) / (np.sqrt(a) * 2 * radius)
    inner = (cos_inc > 0.3).reshape(SIZE)
    assert inner.sum() > 500
    expect = np.where(hit, t, 0).reshape(SIZE)
    np.testing.assert_allclose(depth[inner], expect[inner], rtol=1e-4)
    # outside the sphere's silhouette, nothing is hit
    assert (depth[~hit.reshape(SIZE)] == 0).all()


def test_threads_give_identical_hits():
    ico = trimesh.creation.icosphere(subdivisions=4)
    scene = MeshScene(ico.vertices + [0, 0, 3], ico.faces)
    origin, dirs = camera_rays(K, POSES[1], SIZE)
    a = scene.cast(origin, dirs)
    b = scene.cast(origin, dirs, threads=3)
    for field in ("t", "triangle", "u", "v"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert a.hit.any() and (~a.hit).any()


def test_mesh_scene_rejects_bad_input():
    with pytest.raises(ValueError, match="faces"):
        MeshScene(np.zeros((3, 3)), np.zeros((0, 3), int))
    with pytest.raises(ValueError, match="out of range"):
        MeshScene(np.zeros((3, 3)), np.array([[0, 1, 3]]))


def test_triangle_soup_in_parts_gives_the_nearest_hit_over_all_parts():
    """Split into several Open3D scenes (part_triangles small), a layered soup of triangles
    (three jittered copies of a sphere behind one another, in shuffled order) gives the same
    distances as one scene, and every hit's triangle really lies at that distance."""
    from toolkit.raycast import TriangleSoupScene

    ico = trimesh.creation.icosphere(subdivisions=3)
    rng = np.random.default_rng(3)
    layers = [ico.vertices[ico.faces] * r + [0, 0, 3] + rng.normal(0, 0.002, (len(ico.faces), 3, 3))
              for r in (0.6, 0.8, 1.0)]
    soup = np.concatenate(layers)[rng.permutation(3 * len(ico.faces))].astype(np.float32)
    origin, dirs = camera_rays(K, POSES[1], SIZE)
    one = TriangleSoupScene(soup)
    split = TriangleSoupScene(soup, part_triangles=len(soup) // 3 + 1)
    assert one.parts == 1 and split.parts == 3
    a, b = one.cast(origin, dirs), split.cast(origin, dirs, threads=2)
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.hit, b.hit)
    assert a.hit.any() and (~a.hit).any()
    # the reported triangle is hit at the reported distance (barycentric point on the ray)
    tri = soup[b.triangle[b.hit]]
    p = (1 - b.u[b.hit] - b.v[b.hit])[:, None] * tri[:, 0] + b.u[b.hit, None] * tri[:, 1] \
        + b.v[b.hit, None] * tri[:, 2]
    on_ray = origin + b.t[b.hit, None] * dirs[b.hit]
    np.testing.assert_allclose(p, on_ray, atol=1e-4)
