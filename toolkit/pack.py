"""Benchmark pack format v1: one HDF5 file per split (specified in docs/packs.md).

Imports only numpy, h5py, hdf5plugin and OpenCV so that `eval` and `baseline` can read packs
without loading the builders' heavy dependencies.

Layout::

    /                       attrs: format_version, dataset, split, builder, builder_version,
                                   builder_params (JSON), split_digest, source_checksums (JSON),
                                   num_views, num_samples, content_digest
    /views/ids              (V,) str       view id, unique within the pack
    /views/source_ids       (V,) str       file or frame the view came from
    /views/K                (V, 3, 3) f8   intrinsics in pixels of the stored image
    /views/pose             (V, 4, 4) f8   world-to-camera
    /views/size             (V, 2) i8      (H, W)
    /views/image_format     (V,) str       "raw" | "png" | "jpg"
    /views/images/<v>       raw: (H, W, 3) u1 Blosc-lz4;  png/jpg: (n,) u1, the source file's bytes
    /views/depth/<v>        optional per-view GT depth (H, W) f4 (training splits)
    /samples/names          (S,) str
    /samples/<s>/views      (n,) i8   indices into /views, in the sample's order
    /samples/<s>/depth      (H, W) f4 the keyview's GT depth, 0 = invalid
    /samples/<s>            attrs: name, keyview_idx, [depth_range]
    /samples/<s>/extras/<k> optional extra arrays
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any, Iterable

import cv2
import h5py
import hdf5plugin
import numpy as np

FORMAT_VERSION = 1
IMAGE_FORMATS = ("raw", "png", "jpg")
_STR = h5py.string_dtype("utf-8")
REQUIRED_ATTRS = ("format_version", "dataset", "split", "builder", "builder_version",
                  "builder_params", "split_digest", "source_checksums", "num_views",
                  "num_samples", "content_digest")
REQUIRED_VIEW_FIELDS = ("ids", "source_ids", "K", "pose", "size", "image_format", "images")


class PackError(Exception):
    """A pack that cannot be written or read as format v1; the message names file and field."""


def blosc_lz4() -> dict:
    """Compression for arrays a builder produced (fast to write and read, lossless)."""
    return dict(hdf5plugin.Blosc(cname="lz4", clevel=5, shuffle=hdf5plugin.Blosc.SHUFFLE))


def depth_compression() -> dict:
    """Compression for float32 depth maps (lossless): Blosc-zstd level 3 with byte shuffle.
    Measured on real uint16-mm sensor depth stored as float32 metres (640x480): ~1.2x the PNG's
    size at ~23 ms write / ~5 ms read; Blosc-lz4 is ~2x the PNG (fast, but depth then dominates
    a pack of JPEG views). See bench/pack_io.py."""
    return dict(hdf5plugin.Blosc(cname="zstd", clevel=3, shuffle=hdf5plugin.Blosc.SHUFFLE))


def _pad(i: int) -> str:
    return f"{i:07d}"


def _strs(values) -> list[str]:
    """An HDF5 string dataset's values as Python strings (h5py returns bytes)."""
    return [x.decode() if isinstance(x, bytes) else x for x in values]


def decode_image(data: np.ndarray, image_format: str) -> np.ndarray:
    """Stored image -> H×W×3 uint8 RGB."""
    if image_format == "raw":
        return np.asarray(data)
    img = cv2.imdecode(np.asarray(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise PackError(f"could not decode a {image_format} image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def encoded_format(path_or_bytes: str | Path | bytes) -> str:
    """'png' or 'jpg' from the file's magic bytes."""
    head = bytes(path_or_bytes[:4]) if isinstance(path_or_bytes, (bytes, bytearray)) \
        else Path(path_or_bytes).open("rb").read(4)
    if head.startswith(b"\x89PNG"):
        return "png"
    if head.startswith(b"\xff\xd8"):
        return "jpg"
    raise PackError(f"{path_or_bytes if not isinstance(path_or_bytes, bytes) else 'image bytes'}: "
                    "not a PNG or JPEG file")


def file_sha256(path: str | Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def json_digest(obj: Any) -> str:
    """SHA-256 of a JSON value in canonical form (sorted keys, no whitespace)."""
    return hashlib.sha256(canonical_json(obj).encode()).hexdigest()


def canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_json_default)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


# ---------------------------------------------------------------------------------------------
# Writer


class PackWriter:
    """Streams views and samples into `<path>.partial`, renamed to `path` on `close()`.

    Use as a context manager: an exception (or a kill) leaves no file at `path`. Views are
    written once and referenced by id from samples. The content digest is computed from the
    finished file in canonical order, by the same function `toolkit verify` uses.
    """

    def __init__(self, path: str | Path, *, dataset: str, split: str, builder: str,
                 builder_version: str, builder_params: dict | None = None,
                 split_digest: str = "", source_checksums: dict | None = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp_path = self.path.with_name(self.path.name + ".partial")
        self.tmp_path.unlink(missing_ok=True)
        self._f = h5py.File(self.tmp_path, "w", libver="latest")
        self._f.attrs["format_version"] = FORMAT_VERSION
        self._f.attrs["dataset"] = dataset
        self._f.attrs["split"] = split
        self._f.attrs["builder"] = builder
        self._f.attrs["builder_version"] = builder_version
        self._f.attrs["builder_params"] = canonical_json(builder_params or {})
        self._f.attrs["split_digest"] = split_digest
        self._source_checksums = dict(source_checksums or {})
        views = self._f.create_group("views")
        views.create_group("images")
        views.create_group("depth")
        self._f.create_group("samples")
        self._view_index: dict[str, int] = {}
        self._view_rows: list[tuple[str, str, np.ndarray, np.ndarray, tuple, str]] = []
        self._sample_names: list[str] = []
        self.content_digest: str | None = None

    # views ------------------------------------------------------------------------------------
    def has_view(self, view_id: str) -> bool:
        return view_id in self._view_index

    def add_view(self, view_id: str, *, K, pose, image: np.ndarray | None = None,
                 encoded: bytes | None = None, source_id: str = "",
                 depth: np.ndarray | None = None) -> int:
        """Add a view: either `image` (H×W×3 uint8, stored Blosc-lz4) or `encoded` (the
        source's PNG/JPEG bytes, stored as they are). Returns its index."""
        if view_id in self._view_index:
            raise PackError(f"{self.path}: view id {view_id!r} added twice")
        K = np.asarray(K, dtype=np.float64)
        pose = np.asarray(pose, dtype=np.float64)
        if K.shape != (3, 3):
            raise PackError(f"view {view_id!r}: K must be 3x3, got {K.shape}")
        if pose.shape != (4, 4):
            raise PackError(f"view {view_id!r}: pose must be 4x4, got {pose.shape}")
        if not (np.isfinite(K).all() and np.isfinite(pose).all()):
            raise PackError(f"view {view_id!r}: K or pose is not finite")
        idx = len(self._view_rows)
        key = _pad(idx)
        if (image is None) == (encoded is None):
            raise PackError(f"view {view_id!r}: give exactly one of image= or encoded=")
        if image is not None:
            image = np.asarray(image)
            if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
                raise PackError(f"view {view_id!r}: image must be HxWx3 uint8, got "
                                f"{image.shape} {image.dtype}")
            fmt, size = "raw", image.shape[:2]
            self._f["views/images"].create_dataset(key, data=image, chunks=image.shape,
                                                   **blosc_lz4())
        else:
            fmt = encoded_format(encoded)
            arr = np.frombuffer(encoded, dtype=np.uint8)
            # IMREAD_COLOR as the reader decodes (it applies EXIF orientation, UNCHANGED does not)
            decoded = cv2.imdecode(arr, cv2.IMREAD_COLOR)
            if decoded is None:
                raise PackError(f"view {view_id!r}: encoded {fmt} image does not decode")
            size = decoded.shape[:2]
            self._f["views/images"].create_dataset(key, data=arr)
        if depth is not None:
            depth = _check_depth(depth, size, f"view {view_id!r} depth")
            self._f["views/depth"].create_dataset(key, data=depth, chunks=depth.shape,
                                                  **depth_compression())
        self._view_index[view_id] = idx
        self._view_rows.append((view_id, source_id, K, pose, tuple(int(s) for s in size), fmt))
        return idx

    def add_source_checksum(self, name: str, sha256: str) -> None:
        self._source_checksums[name] = sha256

    # samples ----------------------------------------------------------------------------------
    def add_sample(self, name: str, view_ids: list[str], keyview_idx: int, depth: np.ndarray,
                   depth_range: tuple[float, float] | None = None,
                   extras: dict[str, np.ndarray] | None = None) -> int:
        missing = [v for v in view_ids if v not in self._view_index]
        if missing:
            raise PackError(f"sample {name!r}: views not added: {missing[:5]}")
        if not 0 <= keyview_idx < len(view_ids):
            raise PackError(f"sample {name!r}: keyview_idx {keyview_idx} outside 0..{len(view_ids) - 1}")
        if name in self._sample_names:
            raise PackError(f"sample {name!r} added twice")
        indices = np.array([self._view_index[v] for v in view_ids], dtype=np.int64)
        key_size = self._view_rows[indices[keyview_idx]][4]
        depth = _check_depth(depth, key_size, f"sample {name!r} depth")
        idx = len(self._sample_names)
        g = self._f["samples"].create_group(_pad(idx))
        g.attrs["name"] = name
        g.attrs["keyview_idx"] = int(keyview_idx)
        if depth_range is not None:
            lo, hi = (float(x) for x in depth_range)
            if not 0 < lo < hi:
                raise PackError(f"sample {name!r}: depth_range must be 0 < min < max, got {depth_range}")
            g.attrs["depth_range"] = np.array([lo, hi], dtype=np.float64)
        g.create_dataset("views", data=indices)
        g.create_dataset("depth", data=depth, chunks=depth.shape, **depth_compression())
        if extras:
            eg = g.create_group("extras")
            for k in sorted(extras):
                eg.create_dataset(k, data=np.asarray(extras[k]))
        self._sample_names.append(name)
        return idx

    # finishing --------------------------------------------------------------------------------
    def close(self) -> str:
        """Write the view table and attributes, compute the digest, rename into place."""
        f = self._f
        v = f["views"]
        rows = self._view_rows
        v.create_dataset("ids", data=[r[0] for r in rows], dtype=_STR)
        v.create_dataset("source_ids", data=[r[1] for r in rows], dtype=_STR)
        v.create_dataset("K", data=np.array([r[2] for r in rows]).reshape(-1, 3, 3))
        v.create_dataset("pose", data=np.array([r[3] for r in rows]).reshape(-1, 4, 4))
        v.create_dataset("size", data=np.array([r[4] for r in rows], dtype=np.int64).reshape(-1, 2))
        v.create_dataset("image_format", data=[r[5] for r in rows], dtype=_STR)
        f["samples"].create_dataset("names", data=self._sample_names, dtype=_STR)
        f.attrs["source_checksums"] = canonical_json(self._source_checksums)
        f.attrs["num_views"] = len(rows)
        f.attrs["num_samples"] = len(self._sample_names)
        self.content_digest = compute_content_digest(f)
        f.attrs["content_digest"] = self.content_digest
        f.close()
        os.replace(self.tmp_path, self.path)
        return self.content_digest

    def abort(self) -> None:
        try:
            self._f.close()
        finally:
            self.tmp_path.unlink(missing_ok=True)

    def __enter__(self) -> "PackWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def _check_depth(depth, size, what: str) -> np.ndarray:
    depth = np.asarray(depth)
    if depth.shape != tuple(size):
        raise PackError(f"{what}: shape {depth.shape} does not match the image size {tuple(size)}")
    if not np.issubdtype(depth.dtype, np.floating):
        raise PackError(f"{what}: must be float, got {depth.dtype}")
    depth = depth.astype(np.float32)
    bad = ~np.isfinite(depth) | (depth < 0)
    if bad.any():
        raise PackError(f"{what}: {int(bad.sum())} values are negative, NaN or inf (use 0 for invalid)")
    return depth


# ---------------------------------------------------------------------------------------------
# Digest


def compute_content_digest(f: h5py.File) -> str:
    """SHA-256 over every array and metadata field in a canonical order (not the file bytes,
    which depend on the HDF5 library). Everything except `content_digest` itself."""
    h = hashlib.sha256()

    def put(tag: str, value) -> None:
        h.update(tag.encode() + b"\0")
        if isinstance(value, (bytes, bytearray)):
            h.update(bytes(value))
        elif isinstance(value, np.ndarray):
            a = np.ascontiguousarray(value)
            h.update(f"{a.dtype.str}{a.shape}".encode())
            h.update(a.tobytes())
        else:
            h.update(canonical_json(value).encode())
        h.update(b"\1")

    for key in sorted(k for k in f.attrs if k != "content_digest"):
        val = f.attrs[key]
        put(f"attr:{key}", val.tolist() if isinstance(val, (np.ndarray, np.generic)) else val)
    v = f["views"]
    for name in ("ids", "source_ids", "image_format"):
        put(f"views/{name}", _strs(v[name][()]))
    for name in ("K", "pose", "size"):
        put(f"views/{name}", v[name][()])
    for group in ("images", "depth"):
        for key in sorted(v[group]):
            put(f"views/{group}/{key}", v[group][key][()])
    s = f["samples"]
    put("samples/names", _strs(s["names"][()]))
    for key in sorted(k for k in s if k != "names"):
        g = s[key]
        put(f"samples/{key}/attrs", {k: (g.attrs[k].tolist() if hasattr(g.attrs[k], "tolist")
                                         else g.attrs[k]) for k in sorted(g.attrs)})
        put(f"samples/{key}/views", g["views"][()])
        put(f"samples/{key}/depth", g["depth"][()])
        if "extras" in g:
            for k in sorted(g["extras"]):
                put(f"samples/{key}/extras/{k}", g["extras"][k][()])
    return h.hexdigest()


# ---------------------------------------------------------------------------------------------
# Reader


class Pack:
    """Lazy reader. `len(pack)`, `pack.names`, `pack[i]` or `pack["name"]` -> sample dict:

    images (list of H×W×3 uint8 RGB), intrinsics (list of 3×3 float64), poses (list of 4×4
    float64, keyview-relative: keyview = identity), keyview_idx, depth (keyview GT, float32,
    0 = invalid), depth_range ((min, max) or None), name, view_ids, source_ids, extras (dict).

    The HDF5 handle is opened per process, so a Pack can be shared with forked workers.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise PackError(f"{self.path}: no such pack file")
        self._f: h5py.File | None = None
        self._pid: int | None = None
        f = self._file()
        try:
            self._read_tables(f)
        except OSError as e:   # damaged metadata or table chunks
            self.close()
            raise PackError(f"{self.path}: corrupt pack, cannot read its tables: {e}") from None
        except PackError:
            self.close()
            raise

    def _read_tables(self, f: h5py.File) -> None:
        self.attrs = self._check_schema(f)
        self.names: list[str] = _strs(f["samples/names"][()])
        self._name_to_index = {n: i for i, n in enumerate(self.names)}
        v = f["views"]
        self.view_ids = _strs(v["ids"][()])
        self.view_source_ids = _strs(v["source_ids"][()])
        self.view_formats = _strs(v["image_format"][()])
        self.view_K = v["K"][()]
        self.view_pose = v["pose"][()]
        self.view_size = v["size"][()]

    # file handling ----------------------------------------------------------------------------
    def _file(self) -> h5py.File:
        if self._f is None or self._pid != os.getpid():
            try:
                self._f = h5py.File(self.path, "r")
            except OSError as e:
                raise PackError(f"{self.path}: not a readable HDF5 pack (truncated or corrupt?): {e}") from None
            self._pid = os.getpid()
        return self._f

    def close(self) -> None:
        if self._f is not None and self._pid == os.getpid():
            self._f.close()
        self._f = None

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_f"] = None
        state["_pid"] = None
        return state

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _check_schema(self, f: h5py.File) -> dict:
        missing = [a for a in REQUIRED_ATTRS if a not in f.attrs]
        if missing:
            raise PackError(f"{self.path}: missing pack attribute(s) {missing}: not a finished v1 pack")
        version = int(f.attrs["format_version"])
        if version != FORMAT_VERSION:
            raise PackError(f"{self.path}: format_version {version} is not supported "
                            f"(this toolkit reads version {FORMAT_VERSION})")
        for field in REQUIRED_VIEW_FIELDS:
            if f"views/{field}" not in f:
                raise PackError(f"{self.path}: missing field /views/{field}")
        if "samples/names" not in f:
            raise PackError(f"{self.path}: missing field /samples/names")
        attrs = {}
        for k, val in f.attrs.items():
            attrs[k] = val.item() if isinstance(val, np.generic) else val
        for k in ("builder_params", "source_checksums"):
            try:
                attrs[k] = json.loads(attrs[k])
            except (TypeError, ValueError):
                raise PackError(f"{self.path}: attribute {k} is not valid JSON") from None
        nv, ns = len(f["views/ids"]), len(f["samples/names"])
        if nv != attrs["num_views"] or ns != attrs["num_samples"]:
            raise PackError(f"{self.path}: counts disagree: num_views={attrs['num_views']} vs {nv} "
                            f"stored, num_samples={attrs['num_samples']} vs {ns} stored")
        for fmt in _strs(f["views/image_format"][()]):
            if fmt not in IMAGE_FORMATS:
                raise PackError(f"{self.path}: /views/image_format has {fmt!r}, expected one of {IMAGE_FORMATS}")
        expected = {"ids": (nv,), "source_ids": (nv,), "image_format": (nv,), "K": (nv, 3, 3),
                    "pose": (nv, 4, 4), "size": (nv, 2)}
        for field, shape in expected.items():
            if f[f"views/{field}"].shape != shape:
                raise PackError(f"{self.path}: /views/{field} has shape {f[f'views/{field}'].shape}, "
                                f"expected {shape}")
        return attrs

    # metadata ---------------------------------------------------------------------------------
    @property
    def dataset(self) -> str:
        return self.attrs["dataset"]

    @property
    def split(self) -> str:
        return self.attrs["split"]

    @property
    def content_digest(self) -> str:
        return self.attrs["content_digest"]

    def __len__(self) -> int:
        return len(self.names)

    def __iter__(self) -> Iterable[dict]:
        for i in range(len(self)):
            yield self[i]

    def index_of(self, key: int | str) -> int:
        if isinstance(key, (int, np.integer)):
            i = int(key)
            if not -len(self) <= i < len(self):
                raise IndexError(f"{self.path}: sample {i} outside 0..{len(self) - 1}")
            return i % len(self)
        if key not in self._name_to_index:
            raise KeyError(f"{self.path}: no sample named {key!r}")
        return self._name_to_index[key]

    def _group(self, i: int, what: str):
        try:
            return self._file()["samples"][_pad(i)]
        except KeyError:
            raise PackError(f"{self.path}: missing field /samples/{_pad(i)} ({what})") from None

    def sample_view_indices(self, key: int | str) -> np.ndarray:
        return self._group(self.index_of(key), "views")["views"][()]

    # views ------------------------------------------------------------------------------------
    def read_image(self, view: int) -> np.ndarray:
        try:
            data = self._file()["views/images"][_pad(view)][()]
            return decode_image(data, self.view_formats[view])
        except (KeyError, OSError, PackError) as e:
            raise PackError(f"{self.path}: view {view} ({self.view_ids[view]}): image unreadable: {e}") from None

    def read_view_depth(self, view: int) -> np.ndarray | None:
        try:
            g = self._file()["views/depth"]
            key = _pad(view)
            return g[key][()] if key in g else None
        except (KeyError, OSError) as e:
            raise PackError(f"{self.path}: view {view} ({self.view_ids[view]}): depth unreadable: {e}") from None

    def has_view_depth(self) -> bool:
        return len(self._file()["views/depth"]) > 0

    # samples ----------------------------------------------------------------------------------
    def __getitem__(self, key: int | str) -> dict:
        return self.sample(key)

    def sample(self, key: int | str, *, images: bool = True, view_depths: bool = False) -> dict:
        i = self.index_of(key)
        g = self._group(i, "sample")
        try:
            views = g["views"][()]
            depth = g["depth"][()]
            keyview_idx = int(g.attrs["keyview_idx"])
            dr = g.attrs.get("depth_range")
            extras = {k: g["extras"][k][()] for k in g["extras"]} if "extras" in g else {}
        except (KeyError, OSError) as e:
            raise PackError(f"{self.path}: sample {i} ({self.names[i]}): unreadable field: {e}") from None
        key_pose = self.view_pose[views[keyview_idx]]
        key_inv = np.linalg.inv(key_pose)
        poses = [self.view_pose[v] @ key_inv for v in views]
        poses[keyview_idx] = np.eye(4)
        out = {
            "name": self.names[i],
            "keyview_idx": keyview_idx,
            "intrinsics": [self.view_K[v].copy() for v in views],
            "poses": poses,
            "depth": depth,
            "depth_range": None if dr is None else (float(dr[0]), float(dr[1])),
            "view_ids": [self.view_ids[v] for v in views],
            "source_ids": [self.view_source_ids[v] for v in views],
            "world_to_key": key_pose.copy(),
            "extras": extras,
        }
        if images:
            out["images"] = [self.read_image(int(v)) for v in views]
        if view_depths:
            out["view_depths"] = [self.read_view_depth(int(v)) for v in views]
        return out


def open_packs(paths: Iterable[str | Path]) -> list[Pack]:
    """Packs from files and folders (a folder contributes its *.h5 files, sorted)."""
    out = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            files = sorted(p.glob("*.h5"))
            if not files:
                raise PackError(f"{p}: folder has no *.h5 pack files")
            out.extend(Pack(x) for x in files)
        else:
            out.append(Pack(p))
    return out
