"""The textured-mesh renderer (toolkit.render): texture lookup, shading, anti-aliasing."""
import pickle

import numpy as np
import pytest

from toolkit.render import Photometric, Scene, TexturedMesh, render_view

H, W = 48, 64
F = 80.0
K = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1]])
Z = 2.0


def image_plane(texture, z=Z, flip=False):
    """A quad at depth z that exactly fills the image of the identity camera, with UVs such
    that pixel (x, y) sees texel (x, y) of a W×H texture (v up: image row 0 = v = 1)."""
    corners_px = np.array([[-0.5, -0.5], [W - 0.5, -0.5], [W - 0.5, H - 0.5], [-0.5, H - 0.5]])
    xy = (corners_px - K[:2, 2]) / F * z
    verts = np.column_stack([xy, np.full(4, z)])
    uv = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    if flip:
        faces = faces[:, ::-1]
    return TexturedMesh(verts, faces, uv, texture)


def random_texture(seed=0, shape=(H, W)):
    return np.random.default_rng(seed).integers(0, 256, (*shape, 3), dtype=np.uint8)


def test_texture_lookup_maps_pixels_to_texels_exactly():
    tex = random_texture()
    img, depth = render_view(Scene([image_plane(tex)], ambient=1.0, diffuse=0.0), K, np.eye(4), (H, W))
    assert np.abs(img.astype(int) - tex.astype(int)).max() <= 1
    np.testing.assert_allclose(depth, Z, rtol=1e-6)


def test_bilinear_between_texels():
    # a texture half the image's resolution: pixel centres fall between texel centres, and
    # the rendered value is the bilinear mix of neighbouring texels
    tex = np.zeros((H // 2, W // 2, 3), np.uint8)
    tex[:, ::2] = 200
    img, _ = render_view(Scene([image_plane(tex)], ambient=1.0, diffuse=0.0), K, np.eye(4), (H, W),
                         mipmap=False)
    row = img[H // 2, 8:W - 8, 0].astype(int)
    # texel centre spacing = 2 px, pixel centres at quarter positions: 3/4·a + 1/4·b
    assert set(np.unique(row)) <= {50, 150}


def test_lambert_shading_follows_light_angle():
    tex = np.full((8, 8, 3), 200, np.uint8)
    for deg in (0, 30, 60):
        a = np.radians(deg)
        light = (np.sin(a), 0.0, -np.cos(a))       # towards the camera side of the plane
        img, _ = render_view(Scene([image_plane(tex)], light_direction=light, ambient=0.1,
                                   diffuse=0.8), K, np.eye(4), (H, W))
        expect = 200 * (0.1 + 0.8 * np.cos(a))
        assert abs(img.mean() - expect) < 1.0, (deg, img.mean(), expect)


def test_two_sided_winding_does_not_matter():
    tex = random_texture(1)
    scene_a = Scene([image_plane(tex)], light_direction=(0.2, 0.1, -1))
    scene_b = Scene([image_plane(tex, flip=True)], light_direction=(0.2, 0.1, -1))
    a, _ = render_view(scene_a, K, np.eye(4), (H, W))
    b, _ = render_view(scene_b, K, np.eye(4), (H, W))
    np.testing.assert_array_equal(a, b)


def test_specular_adds_highlight():
    tex = np.full((8, 8, 3), 100, np.uint8)
    plain = image_plane(tex)
    shiny = image_plane(tex)
    shiny.specular, shiny.shininess = 0.5, 20.0
    a, _ = render_view(Scene([plain], light_direction=(0, 0, -1)), K, np.eye(4), (H, W))
    b, _ = render_view(Scene([shiny], light_direction=(0, 0, -1)), K, np.eye(4), (H, W))
    diff = b.astype(int) - a.astype(int)
    assert (diff >= 0).all() and diff[H // 2, W // 2, 0] > 50      # strongest at the centre
    assert diff[H // 2, W // 2, 0] > diff[0, 0, 0]


def test_mipmapping_prevents_aliasing_of_distant_texture():
    # a fine checkerboard: ~13.4 texels per pixel (not an integer, so samples drift across it)
    n = int(13.37 * W)
    tex = (((np.arange(n)[:, None] + np.arange(n)[None, :]) % 2) * 255).astype(np.uint8)
    tex = np.repeat(tex[:, :, None], 3, 2)
    scene = Scene([image_plane(tex)], ambient=1.0, diffuse=0.0)
    with_mip, _ = render_view(scene, K, np.eye(4), (H, W))
    without, _ = render_view(scene, K, np.eye(4), (H, W), mipmap=False)
    assert abs(with_mip.mean() - 127.5) < 3 and with_mip.std() < 3
    assert without.std() > 30          # point-sampling the checkerboard aliases


def test_supersampling_keeps_centre_depth_and_smooths_edges():
    tex = np.full((8, 8, 3), 255, np.uint8)
    # a small bright square in front of a dark plane
    sq = image_plane(tex, z=1.0)
    sq.vertices = sq.vertices * [0.3, 0.3, 1] + [0.013, 0.007, 0]
    bg = image_plane(np.zeros((8, 8, 3), np.uint8), z=3.0)
    scene = Scene([sq, bg], ambient=1.0, diffuse=0.0)
    img1, d1 = render_view(scene, K, np.eye(4), (H, W))
    for k in (2, 3):
        imgk, dk = render_view(scene, K, np.eye(4), (H, W), supersample=k)
        np.testing.assert_array_equal(dk, d1)
        assert set(np.unique(img1[..., 0])) <= {0, 255}
        inter = ((imgk[..., 0] > 10) & (imgk[..., 0] < 245)).sum()
        assert inter > 20          # edge pixels get intermediate coverage values
        assert abs(imgk.astype(float).mean() - img1.astype(float).mean()) < 3


def test_photometric_variation():
    tex = np.full((8, 8, 3), 200, np.uint8)
    scene = Scene([image_plane(tex)], ambient=1.0, diffuse=0.0)
    base, _ = render_view(scene, K, np.eye(4), (H, W))
    half, _ = render_view(scene, K, np.eye(4), (H, W), photometric=Photometric(gain=0.5))
    assert abs(half.mean() - base.mean() / 2) < 1
    tinted, _ = render_view(scene, K, np.eye(4), (H, W),
                            photometric=Photometric(tint=(1.0, 0.5, 1.0)))
    assert tinted[..., 1].mean() < 0.6 * tinted[..., 0].mean()
    p = Photometric.random(np.random.default_rng(0), 1.0)
    assert p != Photometric() and Photometric.random(np.random.default_rng(0), 0.0) == Photometric()


def test_scene_pickles_without_embree_state():
    scene = Scene([image_plane(random_texture())])
    a, _ = render_view(scene, K, np.eye(4), (H, W))
    clone = pickle.loads(pickle.dumps(scene))
    b, _ = render_view(clone, K, np.eye(4), (H, W))
    np.testing.assert_array_equal(a, b)


def test_per_vertex_and_per_corner_uv_agree():
    tex = random_texture(2)
    per_vertex = image_plane(tex)
    per_corner = TexturedMesh(per_vertex.vertices, per_vertex.faces,
                              per_vertex.uv[per_vertex.faces], tex)
    a, _ = render_view(Scene([per_vertex]), K, np.eye(4), (H, W))
    b, _ = render_view(Scene([per_corner]), K, np.eye(4), (H, W))
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("kwargs, match", [
    (dict(vertices=np.zeros((3, 2))), "vertices"),
    (dict(vertices=np.full((3, 3), np.nan)), "finite"),
    (dict(faces=np.array([[0, 1, 5]])), "faces index"),
    (dict(faces=np.zeros((0, 3), int)), "non-empty"),
    (dict(uv=np.zeros((2, 2))), "uv"),
    (dict(texture=np.zeros((4, 4, 3), np.float32)), "uint8"),
])
def test_textured_mesh_validation(kwargs, match):
    base = dict(vertices=np.eye(3), faces=np.array([[0, 1, 2]]), uv=np.zeros((3, 2)),
                texture=np.zeros((4, 4, 3), np.uint8))
    base.update(kwargs)
    with pytest.raises(ValueError, match=match):
        TexturedMesh(**base)


def test_threads_render_identically():
    rng = np.random.default_rng(3)
    quads = []
    for i in range(4):
        q = image_plane(random_texture(i, (32, 32)), z=2.0 + i)
        q.vertices = q.vertices * [0.6, 0.6, 1] + [*rng.normal(0, 0.3, 2), 0]
        quads.append(q)
    scene = Scene(quads)
    Kb = K * [[2], [2], [1]]
    a = render_view(scene, Kb, np.eye(4), (2 * H, 2 * W))
    b = render_view(scene, Kb, np.eye(4), (2 * H, 2 * W), threads=2)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_smooth_normals_are_continuous_across_uv_seams():
    from toolkit.staticthings.meshes import _parametric

    def sphere(u, v):
        th, ph = 2 * np.pi * u, np.pi * (v - 0.5)
        return np.stack([np.cos(ph) * np.cos(th), np.cos(ph) * np.sin(th), np.sin(ph)], 1)

    verts, faces, uv = _parametric(sphere, 16, 8, (1, 1))   # seam column duplicated
    mesh = TexturedMesh(verts + [0, 0, 4], faces, uv, random_texture(), smooth=True)
    c = Scene([mesh]).compiled()
    corner_pos = verts[faces].reshape(-1, 3)
    corner_n = c.corner_normal.reshape(-1, 3)
    seam = np.isclose(corner_pos[:, 1], 0, atol=1e-9) & (corner_pos[:, 0] > 0.1)
    assert seam.sum() >= 2 * 7
    # the corners at one seam position (u = 0 and u = 1 copies) share one normal
    keys = np.round(corner_pos[seam], 6)
    for k in np.unique(keys, axis=0):
        same = corner_n[seam][(keys == k).all(1)]
        assert len(same) >= 2
        np.testing.assert_allclose(same, same[:1].repeat(len(same), 0), atol=1e-6)
    # and it is close to the sphere's normal
    np.testing.assert_allclose(corner_n[seam], corner_pos[seam], atol=0.1)
