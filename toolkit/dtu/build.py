"""`toolkit build dtu`: the DTU test set -> OUT/dtu.robustmvd.h5 (and, with --gt points,
OUT/dtu.points.h5 with GT re-derived from the STL point clouds).

The frozen list (toolkit/splits/data/dtu.json; another list in its schema with --split-file)
defines the samples. Every view's K (1600x1200) and pose (metres) are derived from the MVSNet
cam files (toolkit.dtu.cameras) and checked against the list's inline values: the report prints
the largest deviation, above 1e-5 relative is an error naming sample and view. Views are the
original light-3 PNG bytes, stored once per (scan, view). The published GT is MVSNet's
Depths_raw PFM / 1000 with NaN/inf/<=0 -> 0, exactly as the reference loader reads it.

Work units are scans (toolkit.executor.map_units, cached under WORK so a build resumes): read
and check the keyviews' PFMs; with --gt points/both also build the surfel scene of the scan's
STL cloud, render its keyviews (toolkit.dtu.gt_points) and compare both GTs
(toolkit.dtu.gt_compare). Samples are written in the list's order grouped by scan (for the
published list, which is sorted by name, that is the list's order).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
from contextlib import ExitStack
from dataclasses import asdict
from pathlib import Path

from toolkit.errors import UserError

DESCRIPTION = ("pack the DTU test set (110 samples of 22 scans, 1600x1200) from the DTU and "
               "MVSNet downloads; --gt points re-derives the GT depth from the STL point "
               "clouds (see docs/dtu.md)")
BUILDER_VERSION = "2"   # 2: Embree scenes of <= 8.4M triangles (tie hits)
GT_MODES = ("published", "points", "both")


def _scan_list(text: str) -> list[int]:
    from toolkit.dtu.layout import scan_number

    try:
        out = [scan_number(s) for s in text.replace(",", " ").split()]
    except UserError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    if not out:
        raise argparse.ArgumentTypeError("give one or more scans, e.g. scan1,scan4 or 1,4")
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    from toolkit.dtu.cameras import GRIDS
    from toolkit.gt_depth import PARAM_HELP, GtDepthParams

    p.add_argument("--raw", required=True, metavar="DIR",
                   help="DTU folder holding Rectified/, Depths_raw/ (or dtu/Depths_raw/), "
                        "Cameras/train/ + Cameras/pair.txt (or dtu/Cameras_1/) and Points/stl/ "
                        "(layout and archives in docs/dtu.md)")
    p.add_argument("--rectified-dir", default=None, metavar="DIR",
                   help="folder of scan<N>/rect_<view+1:03d>_3_r5000.png if not DIR/Rectified")
    p.add_argument("--depths-dir", default=None, metavar="DIR",
                   help="folder of scan<N>/depth_map_<view:04d>.pfm if not DIR/Depths_raw")
    p.add_argument("--cameras-dir", default=None, metavar="DIR",
                   help="folder of <view:08d>_cam.txt if not DIR/Cameras/train")
    p.add_argument("--points-dir", default=None, metavar="DIR",
                   help="folder of stl<NNN>_total.ply if not DIR/Points/stl (--gt points/both)")
    p.add_argument("--cam-grid", default="auto", choices=("auto",) + tuple(GRIDS),
                   help="image grid the cam files' K describes: 160x128 (MVSNet Cameras/train), "
                        "640x512 (PatchmatchNet's converted set) or 1600x1200; auto tells them "
                        "apart by the principal point (default: %(default)s)")
    p.add_argument("--gt", default="published", choices=GT_MODES,
                   help="published: MVSNet's Depths_raw (OUT/dtu.robustmvd.h5, the benchmark); "
                        "points: GT ray-cast from the STL point clouds (OUT/dtu.points.h5) and "
                        "its comparison with the published maps; both: both packs "
                        "(default: %(default)s)")
    p.add_argument("--scans", type=_scan_list, default=None, metavar="LIST",
                   help="only these comma-separated scans, e.g. scan1,scan4 (a subset pack)")
    p.add_argument("--split-file", default=None, metavar="FILE",
                   help="a sample list in the schema of toolkit/splits/data/dtu.json to build "
                        "instead of the published one (pack split 'custom')")
    p.add_argument("--allow-missing", action="store_true",
                   help="build the samples whose files are all present and record the others, "
                        "with the missing files, in the pack's builder_params")
    g = p.add_argument_group("GT from points (--gt points/both; see docs/dtu.md)")
    g.add_argument("--cull-margin-px", type=float, default=32.0, metavar="PX",
                   help="keep only cloud points within PX pixels of some keyview's image, "
                        "which saves time and memory; the GT then differs from the whole "
                        "cloud's only within the cloud's noise (docs/dtu.md); negative: keep "
                        "all (default: %(default)s)")
    for name, value in asdict(GtDepthParams()).items():
        g.add_argument("--gt-" + name.replace("_", "-"), dest="gt_" + name, type=type(value),
                       default=value, metavar="V", help=f"{PARAM_HELP[name]} (default: {value})")
    for action in p._actions:
        if action.dest == "jobs":
            action.help = ("worker processes for scans with --gt published; with --gt "
                           "points/both scans run one at a time (each holds a cloud) on N "
                           "threads; the pack does not depend on it (default: %(default)s)")


# ---------------------------------------------------------------------------------------------
# work unit: one scan


def published_depth(depth_mm):
    """Depths_raw (mm) -> metres, NaN/inf/<=0 -> 0 (float32, as the reference loader)."""
    import numpy as np

    d = depth_mm / 1000
    d = np.nan_to_num(d, nan=0.0, posinf=0.0, neginf=0.0)
    d[d <= 0] = 0
    return d.astype(np.float32)


def scan_unit(unit: dict) -> dict:
    """Read and check a scan's keyview PFMs; with points, render the STL GT and compare."""
    from toolkit.formats.pfm import decode_pfm

    out = {"published": {}, "points": {}, "counts": {}, "checksums": {}, "cloud": None}
    pub = {}
    for view, path, name in unit["depths"]:
        try:
            data = Path(path).read_bytes()
        except OSError as e:
            raise UserError(f"{path}: cannot read ({e.strerror})") from None
        d = decode_pfm(data, path)
        if d.shape != tuple(unit["size"]):
            raise UserError(f"{path}: depth map is {d.shape[1]}x{d.shape[0]}, expected "
                            f"{unit['size'][1]}x{unit['size'][0]} (the Rectified images)")
        pub[view] = published_depth(d)
        out["published"][view] = pub[view]
        out["checksums"][name] = hashlib.sha256(data).hexdigest()
    if unit["mode"] != "published":
        from toolkit.dtu import gt_compare, gt_points
        from toolkit.gt_depth import GtDepthParams
        from toolkit.pack import file_sha256

        stl, stl_name = unit["stl"]
        points = gt_points.read_cloud_m(stl)
        out["checksums"][stl_name] = file_sha256(stl)
        views = [v for v, _, _ in unit["depths"]]
        depths, out["cloud"] = gt_points.render_keyviews(
            points, unit["cameras"], unit["size"], GtDepthParams(**unit["params"]),
            unit["margin"], unit["threads"], progress=True)
        del points
        for v, d in zip(views, depths):
            out["points"][v] = d
            out["counts"][v] = gt_compare.keyview_counts(pub[v], d)
    return out


# ---------------------------------------------------------------------------------------------
# planning


def _png_size(path: Path, data: bytes) -> tuple[int, int]:
    """(H, W) from a PNG's IHDR chunk."""
    if not data.startswith(b"\x89PNG\r\n\x1a\n") or data[12:16] != b"IHDR":
        raise UserError(f"{path}: not a PNG file")
    return int.from_bytes(data[20:24], "big"), int.from_bytes(data[16:20], "big")


def _load_list(args):
    from toolkit import splits
    from toolkit.pack import json_digest

    if args.split_file:
        path = Path(args.split_file)
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise UserError(f"--split-file {path}: cannot read a JSON sample list ({e})") from None
        return data, "custom", json_digest(data), str(path)
    return splits.load("dtu"), "robustmvd", splits.digest("dtu"), str(splits.path("dtu"))


def _missing_inputs(samples, layout, mode):
    """MissingInputs: file path -> names of the samples needing it (a missing scan folder is one
    entry). The path is both the recorded name and what the user is shown."""
    from toolkit.missing_inputs import MissingInputs

    missing = MissingInputs()
    seen: dict[Path, bool] = {}

    def need(path: Path, sample: str, folder: Path | None = None) -> None:
        if folder is not None and not seen.setdefault(folder, folder.is_dir()):
            missing.need(f"{folder}/ (folder)", f"{folder}/ (folder)", sample)
            return
        if not seen.setdefault(path, path.is_file()):
            missing.need(str(path), path, sample)

    for s in samples:
        for v in s.views:
            need(layout.cam(v), s.name)
            need(layout.image(s.scan, v), s.name, layout.rectified / f"scan{s.scan}")
        need(layout.depth(s.scan, s.keyview), s.name, layout.depths / f"scan{s.scan}")
        if mode != "published":
            need(layout.stl(s.scan), s.name)
    return missing


def check_against_list(samples, cameras, log) -> dict:
    """Derived K and poses vs the list's inline ones; UserError above MATRIX_RTOL."""
    from toolkit.dtu.split import MATRIX_RTOL
    from toolkit.splits.regen_common import matrix_deviation

    worst = {"K": (0.0, ""), "pose": (0.0, "")}
    for s in samples:
        for i, v in enumerate(s.views):
            cam = cameras[v]
            for what, ours, theirs in (("K", cam.K, s.frozen["intrinsics"][i]),
                                       ("pose", cam.pose, s.frozen["poses"][i])):
                dev = matrix_deviation(ours, theirs)
                where = f"sample {s.name} view {i} (DTU view {v})"
                if not dev <= MATRIX_RTOL:
                    raise UserError(f"{where}: {what} derived from the cam file deviates {dev:.3g} "
                                    f"relative from the frozen list (tolerance {MATRIX_RTOL:g}); "
                                    "wrong Cameras folder or --cam-grid?")
                if dev >= worst[what][0]:
                    worst[what] = (dev, where)
    log(f"K and poses of {sum(len(s.views) for s in samples)} sample views derived from the cam "
        f"files agree with the frozen list: max deviation K {worst['K'][0]:.2g}, pose "
        f"{worst['pose'][0]:.2g} (relative; tolerance {MATRIX_RTOL:g})")
    return {k: v[0] for k, v in worst.items()}


# ---------------------------------------------------------------------------------------------


def run(args: argparse.Namespace) -> int:
    from toolkit.dtu import gt_compare
    from toolkit.dtu.cameras import read_camera
    from toolkit.dtu.layout import DtuLayout, cam_name
    from toolkit.dtu.split import frozen_samples
    from toolkit.executor import drop_cached, map_units
    from toolkit.gt_depth import GtDepthParams
    from toolkit.missing_inputs import keep_buildable, omission_records
    from toolkit.pack import PackWriter, file_sha256

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    raw = Path(args.raw)
    if not raw.is_dir():
        raise UserError(f"--raw {raw}: folder not found")
    if args.jobs < 1:
        raise UserError(f"--jobs {args.jobs}: must be >= 1")
    gparams = GtDepthParams(**{k: getattr(args, "gt_" + k) for k in asdict(GtDepthParams())})
    gparams.check()
    layout = DtuLayout.from_root(raw, rectified=args.rectified_dir, depths=args.depths_dir,
                                 cameras=args.cameras_dir, points=args.points_dir)
    data, split, split_digest, list_path = _load_list(args)
    planned = frozen_samples(data, list_path)
    total = len(planned)
    if args.scans:
        known = sorted({s.scan for s in planned})
        unknown = [s for s in args.scans if s not in known]
        if unknown:
            raise UserError(f"--scans: {', '.join(f'scan{s}' for s in unknown)} not in "
                            f"{list_path}; its scans are {', '.join(f'scan{s}' for s in known)}")
        planned = [s for s in planned if s.scan in args.scans]
        if split == "robustmvd" and len(planned) < total:
            split = "robustmvd-subset"

    samples, omitted = keep_buildable(
        planned, _missing_inputs(planned, layout, args.gt), args.allow_missing,
        name_of=lambda s: s.name, docs="docs/dtu.md",
        point="--rectified-dir/--depths-dir/--cameras-dir/--points-dir at them", warn=log)

    views = sorted({v for s in samples for v in s.views})
    cameras = {v: read_camera(layout.cam(v), args.cam_grid) for v in views}
    grids = sorted({c.grid for c in cameras.values()})
    log(f"cameras: {len(views)} cam files in {layout.cameras}, K on the {', '.join(grids)} grid "
        "-> 1600x1200 (docs/dtu.md)")
    deviation = check_against_list(samples, cameras, log)
    checksums = {f"Cameras/{cam_name(v)}": file_sha256(layout.cam(v)) for v in views}

    by_scan: dict[int, list] = {}
    for s in samples:
        by_scan.setdefault(s.scan, []).append(s)
    units, keys = _plan_units(by_scan, layout, cameras, args, gparams)

    out_dir = Path(args.out)
    work = Path(args.work_dir) if args.work_dir else out_dir / ".work" / "dtu"
    params = {"split": split, "split_file": args.split_file, "gt": args.gt,
              "scans": args.scans, "cam_grid": grids, "allow_missing": bool(args.allow_missing),
              "max_deviation_from_list": deviation,
              "omitted": omission_records(omitted)}
    outputs = []      # (kind, path, split, builder_params)
    if args.gt in ("published", "both"):
        outputs.append(("published", out_dir / f"dtu.{split}.h5", split, params))
    if args.gt in ("points", "both"):
        psplit = "points" if split == "robustmvd" else f"{split}.points"
        pparams = dict(params, gt="points", gt_params=gparams.to_dict(),
                       cull_margin_px=args.cull_margin_px)
        outputs.append(("points", out_dir / f"dtu.{psplit}.h5", psplit, pparams))

    pooled, report = {}, {}
    with ExitStack() as stack:       # an error aborts every pack: nothing half-written stays
        writers = {kind: stack.enter_context(PackWriter(
            path, dataset="dtu", split=sp, builder="dtu", builder_version=BUILDER_VERSION,
            builder_params=pp, split_digest=split_digest, source_checksums=checksums))
            for kind, path, sp, pp in outputs}
        parallel = args.gt == "published" or args.scheduler
        results = map_units(scan_unit, units, keys=keys, jobs=args.jobs if parallel else 1,
                            scheduler=args.scheduler, cache_dir=work, desc="dtu scans")
        for (scan, ss), res in zip(by_scan.items(), results):
            _add_scan(writers, layout, cameras, ss, res)
            if args.gt != "published":
                counts = [res["counts"][v] for v in dict.fromkeys(s.keyview for s in ss)]
                pooled[scan] = gt_compare.pool(counts)
                report[f"scan{scan}"] = dict(gt_compare.summary(pooled[scan]),
                                             cloud=res["cloud"])
    drop_cached(work, keys, remove_empty_parent=not args.work_dir)

    n_views = len({(s.scan, v) for s in samples for v in s.views})
    for kind, path, _, _ in outputs:
        print(f"wrote {path}: {len(samples)} of {total} samples, {n_views} views"
              + (f" ({len(omitted)} omitted: missing inputs, listed in builder_params)"
                 if omitted else "")
              + f", content digest {writers[kind].content_digest}")
    if pooled:
        _report_comparison(pooled, report, outputs, log)
    return 0


def _plan_units(by_scan, layout, cameras, args, gparams):
    """One work unit per scan, and its cache key (which changes with the files' path, size
    and mtime, the cameras and, for the points route, the GT parameters)."""
    from toolkit.dtu.cameras import FULL_SIZE
    from toolkit.dtu.layout import depth_name, stl_name
    from toolkit.pack import json_digest

    points = args.gt != "published"
    units, keys = [], []
    for scan, ss in by_scan.items():
        kvs = list(dict.fromkeys(s.keyview for s in ss))
        depths = [(v, str(layout.depth(scan, v)), f"Depths_raw/scan{scan}/{depth_name(v)}")
                  for v in kvs]
        unit = dict(scan=scan, mode=args.gt, size=FULL_SIZE, depths=depths,
                    cameras=[(cameras[v].K, cameras[v].pose) for v in kvs],
                    stl=(str(layout.stl(scan)), f"Points/stl/{stl_name(scan)}"),
                    params=gparams.to_dict(), margin=args.cull_margin_px, threads=args.jobs)
        files = [Path(p) for _, p, _ in depths] + ([layout.stl(scan)] if points else [])
        ident = [(str(f.resolve()), f.stat().st_size, f.stat().st_mtime_ns) for f in files]
        key = json_digest({"v": BUILDER_VERSION, "mode": args.gt, "files": ident,
                           "cams": unit["cameras"],
                           "gt": [unit["params"], unit["margin"]] if points else None})
        units.append(unit)
        keys.append(f"scan{scan}-{args.gt}-{key[:12]}")
    return units, keys


def _add_scan(writers: dict, layout, cameras, samples, res) -> None:
    """A scan's samples (views first) into each pack, with that pack's GT."""
    import numpy as np

    from toolkit.dtu import gt_compare

    for w in writers.values():
        for name, sha in res["checksums"].items():
            w.add_source_checksum(name, sha)
    for s in samples:
        ids = _add_views(list(writers.values()), layout, cameras, s)
        for kind, w in writers.items():
            extras = {"scan": np.int64(s.scan), "dtu_views": np.array(s.views, dtype=np.int64)}
            if kind == "points":
                extras["gt_comparison"] = np.bytes_(json.dumps(
                    gt_compare.summary(res["counts"][s.keyview])).encode())
            w.add_sample(s.name, ids, s.keyview_idx, res[kind][s.keyview],
                         depth_range=s.depth_range, extras=extras)


def _add_views(writers, layout, cameras, s) -> list[str]:
    """The sample's view ids, adding views not yet in the packs (PNG bytes, size checked)."""
    from toolkit.dtu.cameras import FULL_SIZE
    from toolkit.dtu.layout import image_name

    ids = []
    for v in s.views:
        vid = f"scan{s.scan}/images/{v:08d}.png"
        ids.append(vid)
        todo = [w for w in writers if not w.has_view(vid)]
        if not todo:
            continue
        path = layout.image(s.scan, v)
        try:
            data = path.read_bytes()
        except OSError as e:
            raise UserError(f"{path}: cannot read ({e.strerror})") from None
        size = _png_size(path, data)
        if size != FULL_SIZE:
            raise UserError(f"{path}: image is {size[1]}x{size[0]}, expected "
                            f"{FULL_SIZE[1]}x{FULL_SIZE[0]} (DTU Rectified full resolution; "
                            "the training data's 640x512 scan*_train images are crops)")
        source = f"Rectified/scan{s.scan}/{image_name(v)}"
        sha = hashlib.sha256(data).hexdigest()
        for w in todo:
            w.add_view(vid, K=cameras[v].K, pose=cameras[v].pose, encoded=data,
                       source_id=source)
            w.add_source_checksum(source, sha)
    return ids


def _report_comparison(pooled: dict, report: dict, outputs, log) -> None:
    """Per scan and overall figures of points vs published GT, printed and written as JSON
    next to the points pack."""
    from toolkit.dtu import gt_compare

    overall = gt_compare.summary(gt_compare.pool(list(pooled.values())))
    log("GT from points vs published depth maps (coverage = share of all pixels; relative "
        "difference on pixels where both are valid):")
    log(gt_compare.HEADER)
    for scan, c in pooled.items():
        log(gt_compare.row(f"scan{scan}", gt_compare.summary(c)))
    log(gt_compare.row("all", overall))
    path = next(p for kind, p, _, _ in outputs if kind == "points")
    out = path.with_name(path.name[:-len(".h5")] + ".comparison.json")
    tmp = out.with_name(out.name + ".partial")
    tmp.write_text(json.dumps({"overall": overall, "scans": report}, indent=1) + "\n")
    tmp.replace(out)
    log(f"wrote {out}")
