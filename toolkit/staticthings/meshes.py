"""Object shapes: built-in procedural meshes with UVs, and mesh files from a --meshes folder.

Every shape comes out normalised: centred on its bounding-box centre and scaled to a bounding
sphere of radius 1, with per-face-corner UVs (M, 3, 2). Procedural shapes are parametric
surfaces (sphere, torus, cylinder, cone, capsule-like superquadrics) and boxes, bent, twisted,
tapered and bumped by smooth random deformations, and sometimes several glued together.
Mesh files keep their own UVs when they have them and otherwise get a box projection.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolkit.staticthings.files import list_input_files

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".off", ".stl")


@dataclass
class Shape:
    vertices: np.ndarray   # (N, 3), bounding sphere radius 1 around the origin
    faces: np.ndarray      # (M, 3)
    uv: np.ndarray         # (M, 3, 2) per face corner
    smooth: bool           # curved surface: interpolate normals
    name: str = ""


# ---------------------------------------------------------------------------------------------
# procedural


def _grid_faces(nu: int, nv: int) -> np.ndarray:
    """Two triangles per cell of an (nv+1)×(nu+1) vertex grid (row-major, v rows)."""
    i, j = np.meshgrid(np.arange(nu), np.arange(nv))
    a = (j * (nu + 1) + i).ravel()
    b, c, d = a + 1, a + nu + 1, a + nu + 2
    return np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])


def _parametric(fn, nu: int, nv: int, tiles: tuple[float, float]) -> tuple[np.ndarray, ...]:
    """Vertices, faces and corner UVs of the surface fn(u, v) for u, v in [0, 1]. Seams keep
    duplicated vertices so that UVs stay continuous."""
    u, v = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1))
    verts = fn(u.ravel(), v.ravel())
    faces = _grid_faces(nu, nv)
    uv = np.stack([u.ravel() * tiles[0], v.ravel() * tiles[1]], 1)[faces]
    return verts, faces, uv


def _superquadric(rng):
    """Sphere-like to cube-like to pinched shapes (superellipsoid exponents)."""
    e1, e2 = rng.uniform(0.3, 2.0, 2) if rng.random() < 0.6 else (1.0, 1.0)
    ax = rng.uniform(0.5, 1.0, 3)

    def spow(x, e):
        return np.sign(x) * np.abs(x) ** e

    def fn(u, v):
        th, ph = 2 * np.pi * u, np.pi * (v - 0.5)
        return np.stack([ax[0] * spow(np.cos(ph), e1) * spow(np.cos(th), e2),
                         ax[1] * spow(np.cos(ph), e1) * spow(np.sin(th), e2),
                         ax[2] * spow(np.sin(ph), e1)], 1)
    return _parametric(fn, 64, 32, (int(rng.integers(1, 4)), int(rng.integers(1, 3)))), "superquadric"


def _torus(rng):
    r = rng.uniform(0.15, 0.45)

    def fn(u, v):
        th, ph = 2 * np.pi * u, 2 * np.pi * v
        return np.stack([(1 + r * np.cos(ph)) * np.cos(th), (1 + r * np.cos(ph)) * np.sin(th),
                         r * np.sin(ph)], 1)
    return _parametric(fn, 64, 24, (int(rng.integers(2, 6)), 1)), "torus"


def _lathe(rng):
    """A surface of revolution with a random smooth profile, closed at both ends (cylinders,
    cones, vases, bottles)."""
    knots = rng.uniform(0.2, 1.0, int(rng.integers(2, 6)))
    height = rng.uniform(1.0, 3.0)

    def radius(v):
        r = np.interp(v, np.linspace(0, 1, len(knots)), knots)
        cap = np.clip(np.minimum(v, 1 - v) / 0.03, 0, 1)   # close the ends
        return r * np.sqrt(cap)

    def fn(u, v):
        th = 2 * np.pi * u
        rr = radius(v)
        return np.stack([rr * np.cos(th), rr * np.sin(th), height * (v - 0.5)], 1)
    return _parametric(fn, 48, 40, (int(rng.integers(1, 4)), int(rng.integers(1, 3)))), "lathe"


def _box(rng):
    """A box with one quad (subdivided) per side, each side its own UV square."""
    ext = rng.uniform(0.3, 1.0, 3)
    n = 6
    verts, faces, uvs = [], [], []
    for axis in range(3):
        for sign in (-1, 1):
            a1, a2 = [k for k in range(3) if k != axis]
            s, t = np.meshgrid(np.linspace(-1, 1, n + 1), np.linspace(-1, 1, n + 1))
            p = np.zeros((s.size, 3))
            p[:, axis] = sign * ext[axis]
            p[:, a1] = s.ravel() * ext[a1]
            p[:, a2] = t.ravel() * ext[a2]
            f = _grid_faces(n, n)
            uv = np.stack([(s.ravel() + 1) / 2, (t.ravel() + 1) / 2], 1)[f]
            faces.append(f + sum(len(x) for x in verts))
            verts.append(p)
            uvs.append(uv)
    return (np.concatenate(verts), np.concatenate(faces), np.concatenate(uvs)), "box"


def _deform(rng, v: np.ndarray) -> np.ndarray:
    """Random smooth deformations: taper, twist, bend and low-frequency bumps."""
    v = v.copy()
    if rng.random() < 0.4:   # taper along z
        k = rng.uniform(-0.6, 0.6)
        v[:, :2] *= (1 + k * v[:, 2:3] / max(np.abs(v[:, 2]).max(), 1e-9))
    if rng.random() < 0.4:   # twist around z
        a = rng.uniform(-1.5, 1.5) * v[:, 2]
        c, s = np.cos(a), np.sin(a)
        v[:, 0], v[:, 1] = c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]
    if rng.random() < 0.3:   # bend: x += k z²
        v[:, 0] += rng.uniform(-0.5, 0.5) * v[:, 2] ** 2
    if rng.random() < 0.5:   # bumps: a few random sinusoids of position, applied radially
        bump = np.zeros(len(v))
        for _ in range(3):
            w = rng.normal(0, 3.0, 3)
            bump += np.sin(v @ w + rng.uniform(0, 2 * np.pi))
        r = np.linalg.norm(v, axis=1, keepdims=True)
        v += v / np.maximum(r, 1e-9) * (rng.uniform(0.02, 0.12) * bump[:, None])
    return v


def random_rotation(rng) -> np.ndarray:
    """A uniformly random rotation matrix (from a random unit quaternion)."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


_PRIMITIVES = (_superquadric, _torus, _lathe, _box)


def procedural_shape(rng: np.random.Generator) -> Shape:
    """A random object: one primitive (deformed), or 2–3 glued together."""
    parts = int(rng.choice([1, 1, 1, 2, 3]))
    verts, faces, uvs, names, smooth = [], [], [], [], []
    for k in range(parts):
        (v, f, uv), name = _PRIMITIVES[int(rng.integers(len(_PRIMITIVES)))](rng)
        v = _deform(rng, v)
        if k > 0:   # attach further parts around the first, rotated and smaller
            v = (v * rng.uniform(0.4, 0.8)) @ random_rotation(rng).T + rng.normal(0, 0.6, 3)
        faces.append(f + sum(len(x) for x in verts))
        verts.append(v)
        uvs.append(uv)
        names.append(name)
        smooth.append(name != "box")
    v = np.concatenate(verts)
    shape = Shape(v, np.concatenate(faces), np.concatenate(uvs),
                  smooth=all(smooth), name="+".join(names))
    return normalise(shape)


def normalise(shape: Shape) -> Shape:
    """Centre on the bounding-box centre, scale to bounding-sphere radius 1."""
    v = shape.vertices
    used = v[np.unique(shape.faces)]          # unreferenced vertices do not count
    centre = (used.min(0) + used.max(0)) / 2
    v = v - centre
    r = float(np.linalg.norm(used - centre, axis=1).max())
    return Shape(v / r, shape.faces, shape.uv, shape.smooth, shape.name)


# ---------------------------------------------------------------------------------------------
# from files


def list_mesh_files(folder: str | Path) -> list[Path]:
    """Mesh files under `folder` (recursively; ShapeNet's <synset>/<model>/models/*.obj layout
    works), sorted; UserError if there are none."""
    return list_input_files(folder, MESH_SUFFIXES, "--meshes", "mesh files")


def box_projection_uv(vertices: np.ndarray, faces: np.ndarray, tiles: float = 2.0) -> np.ndarray:
    """Per-corner UVs by projecting each face onto the box side its normal points to most."""
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    axis = np.argmax(np.abs(n), axis=1)
    keep = np.array([[1, 2], [0, 2], [0, 1]])[axis]             # (M, 2) the other two axes
    uv = np.take_along_axis(tri, keep[:, None, :].repeat(3, 1), axis=2)
    return (uv + 1.0) * (tiles / 2.0)


def load_shape(path: str | Path, max_faces: int = 200_000) -> Shape:
    """A mesh file as a normalised Shape. Raises ValueError (naming the file) when it cannot be
    read or is degenerate: no faces, non-finite vertices, zero extent, no face with area."""
    import trimesh

    path = Path(path)
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as e:   # noqa: BLE001 - trimesh raises many types for bad files
        raise ValueError(f"{path}: not a readable mesh ({type(e).__name__}: {e})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{path}: degenerate mesh (no triangles)")
    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64)
    if not np.isfinite(v).all():
        raise ValueError(f"{path}: degenerate mesh (non-finite vertex coordinates)")
    area = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    extent = float(np.ptp(v, axis=0).max()) if len(v) else 0.0
    good = area > 1e-12 * max(extent, 1e-30) ** 2
    if extent <= 0 or not good.any():
        raise ValueError(f"{path}: degenerate mesh (zero extent or all triangles of zero area)")
    if len(f) > max_faces:
        raise ValueError(f"{path}: {len(f)} triangles, more than the {max_faces} allowed")
    uv_v = getattr(mesh.visual, "uv", None)
    uv = None
    if uv_v is not None:
        uv_v = np.asarray(uv_v, np.float64)
        if uv_v.shape == (len(v), 2) and np.isfinite(uv_v).all() and np.ptp(uv_v, axis=0).min() > 0:
            uv = uv_v[f]
    f = f[good]
    if uv is not None:
        uv = uv[good]
    shape = normalise(Shape(v, f, np.zeros((len(f), 3, 2)), smooth=False, name=path.stem))
    if uv is None:
        uv = box_projection_uv(shape.vertices, shape.faces)
    shape.uv = uv
    return shape
