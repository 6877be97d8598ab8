"""`toolkit build tnt`: the Tanks and Temples test set from the public download.

Per scene, each stage cached under WORK/<Scene>/ so that a build resumes where it stopped:

1. inputs: images 000001.jpg… checked against the `_COLMAP_SfM.log` (image file number n is log
   entry n−1 and split image index n−1, i.e. `images/%08d.jpg` % (n−1));
2. sfm: pycolmap SIFT + matching + incremental mapping (one shared camera) + PINHOLE
   undistortion (toolkit.tnt.reconstruct);
3. align: camera-centre similarity with RANSAC against the reference trajectory, then three ICP
   stages with scaling against the GT cloud (toolkit.tnt.align) -> align.json;
4. samples: the frozen split (toolkit.splits "tnt") or, for other scenes and with --regen,
   keyviews every --keyview-stride images with the colmap_input top-10 sources (toolkit.views);
5. gt: per-keyview GT depth by ray casting GT-cloud surfels (toolkit.gt_depth), one cached
   work unit per keyview.

A scene that fails is reported and the others go on; its finished stages stay cached. The pack
is written only when every requested scene succeeded, reading the GT depth maps back from the
cache one at a time (scene_depths), so memory holds one depth map, not all of them.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import re
import sys
from dataclasses import asdict
from pathlib import Path

from toolkit.errors import UserError

DESCRIPTION = ("Tanks and Temples test set from the public download: COLMAP reconstruction, "
               "alignment to the GT frame, GT depth from the laser scan")
BUILDER_VERSION = "3"   # 2: crop test per GT point, octagonal edge windows; 3: Embree scenes of <= 8.4M triangles (tie hits)
PUBLISHED_SCENES = ("Barn", "Church", "Courthouse", "Ignatius")
NUM_SOURCES = 10


def add_arguments(p: argparse.ArgumentParser) -> None:
    from toolkit.gt_depth import GtDepthParams
    from toolkit.tnt.reconstruct import SfmParams

    p.add_argument("--raw", required=True, metavar="DIR",
                   help="folder with one subfolder per scene as the T&T download unpacks: "
                        "<Scene>/000001.jpg… (or <Scene>/images/), <Scene>/<Scene>.ply, "
                        "<Scene>.json, <Scene>_trans.txt, <Scene>_COLMAP_SfM.log")
    p.add_argument("--scenes", nargs="+", metavar="SCENE", default=None,
                   help="scenes to build (default: %s)" % " ".join(PUBLISHED_SCENES))
    p.add_argument("--regen", action="store_true",
                   help="recompute keyviews and source views from our reconstruction, report "
                        "the differences against the frozen list, and write tnt.regen.h5")
    p.add_argument("--keyview-stride", type=int, default=20, metavar="N",
                   help="regenerated keyviews: every N-th image index (default: %(default)s)")
    p.add_argument("--keyview-offset", type=int, default=0, metavar="K",
                   help="regenerated keyviews: indices K, K+N, … (default: %(default)s)")
    g = p.add_argument_group("reconstruction (pycolmap, CPU)")
    d = SfmParams()
    g.add_argument("--camera-model", default=d.camera_model,
                   help="COLMAP camera model, one camera shared by all images "
                        "(default: %(default)s)")
    g.add_argument("--max-features", type=int, default=d.max_num_features, metavar="N",
                   help="SIFT features per image (default: %(default)s)")
    g.add_argument("--matcher", choices=("auto", "exhaustive", "sequential"), default=d.matcher,
                   help="auto: exhaustive up to --exhaustive-max images, else sequential "
                        "(default: %(default)s)")
    g.add_argument("--exhaustive-max", type=int, default=d.exhaustive_max_images, metavar="N",
                   help="largest image count matched exhaustively by --matcher auto "
                        "(default: %(default)s)")
    g.add_argument("--overlap", type=int, default=d.sequential_overlap, metavar="N",
                   help="sequential matching: neighbours per image (default: %(default)s)")
    g.add_argument("--vocab-tree", default="", metavar="FILE",
                   help="sequential matching: a COLMAP vocabulary tree file adds COLMAP's "
                        "loop detection (default: none)")
    g.add_argument("--loop-keyframes", type=int, default=d.loop_keyframes, metavar="K",
                   help="sequential matching: every K-th image is also matched against every "
                        "other K-th image, which closes loops without a vocabulary tree "
                        "((N/K)²/2 extra pairs for N images; 0: off; default: %(default)s)")
    g.add_argument("--no-final-ba", action="store_true",
                   help="skip the robust (Cauchy, 1 px) global bundle adjustment after "
                        "incremental mapping")
    g.add_argument("--parallel-mapping", action="store_true",
                   help="run incremental mapping and bundle adjustment on --jobs threads too "
                        "(by default one thread): faster for large scenes, but NOT "
                        "bit-reproducible, since Ceres then sums in a thread-dependent order")
    g = p.add_argument_group("alignment")
    g.add_argument("--tau", type=float, default=None, metavar="M",
                   help="ICP voxel size τ in metres (default: the T&T toolbox value of the "
                        "scene: Barn 0.01, Church 0.025, Courthouse 0.025, Ignatius 0.003, …)")
    g.add_argument("--ransac-threshold", type=float, default=0.01, metavar="F",
                   help="camera-centre RANSAC inlier distance as a fraction of the reference "
                        "trajectory's bounding-box diagonal (default: %(default)s)")
    g.add_argument("--no-rotation-refinement", action="store_true",
                   help="keep the rotation of the camera-centre similarity instead of "
                        "re-estimating it from the camera orientations")
    g.add_argument("--no-icp", action="store_true",
                   help="align by camera centres only (skip the three ICP stages)")
    g.add_argument("--icp-max-rotation-sigmas", type=float, default=3.0, metavar="K",
                   help="keep the ICP result only if the rotation it adds to the camera "
                        "alignment stays within K standard errors of the camera orientations' "
                        "mean (per-axis spread from the median per-camera orientation error, "
                        "/ sqrt(cameras)) (default: %(default)s)")
    g.add_argument("--icp-max-rms-growth", type=float, default=1.5, metavar="F",
                   help="keep the ICP result only if the camera-centre RMS against the "
                        "reference stays below F x its value before ICP "
                        "(default: %(default)s)")
    g = p.add_argument_group("GT depth (see docs/tnt.md)")
    from toolkit.gt_depth import PARAM_HELP
    for name, value in asdict(GtDepthParams()).items():
        g.add_argument("--gt-" + name.replace("_", "-"), dest="gt_" + name, type=type(value),
                       default=value, metavar="V", help=f"{PARAM_HELP[name]} (default: {value})")
    # the common builder options mean something narrower here
    for action in p._actions:
        if action.dest == "jobs":
            action.help = ("threads for COLMAP (features, matching, undistortion; mapping only "
                           "with --parallel-mapping) and for Embree GT casting; keyviews are "
                           "rendered one after another; the pack does not depend on it "
                           "(default: %(default)s)")
        elif action.dest == "scheduler":
            action.help = "not supported by this builder (the GT stage holds the whole cloud)"


# ---------------------------------------------------------------------------------------------
# inputs

_IMAGE_RE = re.compile(r"^(\d+)\.(jpg|jpeg|png)$", re.IGNORECASE)


def scene_inputs(raw: Path, scene: str) -> dict:
    """Paths of a scene's files, images checked against its trajectory log."""
    from toolkit.tnt import formats

    d = raw / scene
    if not d.is_dir():
        raise UserError(f"{d}: scene folder not found (expected {raw}/<Scene>/ as the T&T "
                        "download unpacks)")
    files = {k: d / f"{scene}{suffix}" for k, suffix in
             (("ply", ".ply"), ("crop", ".json"), ("trans", "_trans.txt"),
              ("log", "_COLMAP_SfM.log"))}
    for k, f in files.items():
        if not f.is_file():
            raise UserError(f"{f}: missing ({k} file of scene {scene})")
    image_dir = d / "images" if (d / "images").is_dir() else d
    found = {}
    for f in image_dir.iterdir():
        m = _IMAGE_RE.match(f.name)
        if m:
            found[int(m.group(1))] = f.name
    if not found:
        raise UserError(f"{image_dir}: no images named 000001.jpg, 000002.jpg, …")
    log = formats.read_log(files["log"])
    expected = set(range(1, len(log) + 1))
    missing = sorted(expected - set(found))
    extra = sorted(set(found) - expected)
    if missing or extra:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing (e.g. {_num_name(missing[0])})")
        if extra:
            parts.append(f"{len(extra)} extra (e.g. {found[extra[0]]})")
        raise UserError(f"{image_dir}: images do not match {files['log'].name} "
                        f"({len(log)} poses, expected 000001.jpg … {_num_name(len(log))}): "
                        + ", ".join(parts))
    names = [found[n] for n in range(1, len(log) + 1)]
    return dict(files=files, image_dir=image_dir, names=names, log=log)


def check_registered(scene: str, registered: list[str], needed: list[str] | None) -> None:
    """The reconstruction must hold every image the samples need (and at least 3)."""
    if len(registered) < 3:
        raise UserError(f"scene {scene}: the reconstruction registered only "
                        f"{len(registered)} images")
    have = set(registered)
    missing = [n for n in (needed or []) if n not in have]
    if missing:
        raise UserError(f"scene {scene}: {len(missing)} images of the frozen split were not "
                        f"registered by the reconstruction (e.g. {missing[0]}); try --matcher "
                        "exhaustive or more --max-features")


def _num_name(n: int) -> str:
    return f"{n:06d}.jpg"


def split_index(name: str) -> int:
    """Image file name (1-based number) -> split / log index (0-based)."""
    return int(_IMAGE_RE.match(name).group(1)) - 1


# ---------------------------------------------------------------------------------------------
# stages


def reconstruction_digest(rec) -> str:
    """Digest of the registered images' names, poses and intrinsics: the alignment (and the
    GT keyviews, whose cache is keyed by it) is redone when the reconstruction changes."""
    import hashlib

    import numpy as np

    h = hashlib.sha256()
    for name in rec.names:
        h.update(name.encode())
        h.update(np.ascontiguousarray(rec.pose[name], np.float64).tobytes())
        h.update(np.ascontiguousarray(rec.K[name], np.float64).tobytes())
    return h.hexdigest()


def align_scene(scene: str, inp: dict, rec, get_cloud, crop, args, work: Path,
                log) -> dict:
    """Similarity ours -> GT frame, cached in work/align.json (with the digest of the
    reconstruction it aligns); get_cloud() reads the GT cloud, checked against the crop."""
    import numpy as np

    from toolkit.tnt import align, formats

    path = work / "align.json"
    sfm_digest = reconstruction_digest(rec)
    if path.is_file():
        cached = json.loads(path.read_text())
        if cached.get("sfm_digest") == sfm_digest:
            return cached
        log("  align: the reconstruction changed since the cached alignment; aligning again")
    cloud = get_cloud()   # read, and checked against the crop, before anything uses it
    trans = formats.read_trans(inp["files"]["trans"])
    ref = align.reference_cameras(inp["log"], trans)
    ours = np.array([rec.centre(n) for n in rec.names])
    theirs = np.array([ref[split_index(n)][:3, 3] for n in rec.names])
    ext = float(np.linalg.norm(theirs.max(0) - theirs.min(0)))
    res = align.ransac_similarity(ours, theirs, args.ransac_threshold * ext, seed=0)
    log(f"  align: {int(res.inliers.sum())}/{len(ours)} camera centres agree, "
        f"RMS {res.rms:.4f} m")
    S = res.similarity
    inl = np.flatnonzero(res.inliers)
    ours_inl = [rec.pose[rec.names[i]] for i in inl]            # world-to-camera
    ref_inl = [ref[split_index(rec.names[i])] for i in inl]     # camera-to-world
    if not args.no_rotation_refinement:
        S = align.refine_rotation(S, ours_inl, ref_inl, ours[inl], theirs[inl])
        err = np.linalg.norm(align.transform_points(S, ours) - theirs, axis=1)[inl]
        res.rms = float(np.sqrt((err ** 2).mean()))
        log(f"  align: rotation from camera orientations, centre RMS {res.rms:.4f} m")
    stages, icp_check = [], None
    if not args.no_icp:
        tau = args.tau if args.tau is not None else align.SCENE_TAU.get(scene)
        if tau is None:
            raise UserError(f"scene {scene}: no ICP voxel size known; pass --tau METRES "
                            "(or --no-icp)")
        S_icp, rep = align.refine_icp(rec.points, cloud, S, tau, crop=crop)
        stages = [asdict(r) for r in rep]
        after = np.linalg.norm(align.transform_points(S_icp, ours) - theirs, axis=1)
        rms_icp = float(np.sqrt((after[res.inliers] ** 2).mean()))
        # ICP on sparse points can slide along dominant planes or tilt the frame; keep it only
        # while the cameras stay as consistent with the reference trajectory as before: centres
        # within the RMS tolerance, and the frame's rotation within what the camera
        # orientations pin down (a few standard errors of their mean)
        rot_errors = align.orientation_errors(S, ours_inl, ref_inl)
        rot_tol = align.orientation_tolerance(rot_errors, args.icp_max_rotation_sigmas)
        rot_icp = align.rotation_between(S, S_icp)
        accepted = (rms_icp <= args.icp_max_rms_growth * res.rms) and \
            (args.no_rotation_refinement or rot_icp <= rot_tol)
        icp_check = dict(centre_rms_after=rms_icp, rotation_deg=rot_icp,
                         rotation_tolerance_deg=rot_tol, accepted=bool(accepted))
        log("  align: ICP " + ", ".join(f"fitness {r.fitness:.2f} rmse {r.rmse:.4f}"
                                         for r in rep)
            + f"; camera RMS {res.rms:.4f} -> {rms_icp:.4f} m, frame turned {rot_icp:.4f}° "
            f"(orientations allow {rot_tol:.4f}°): "
            + ("accepted" if accepted else "rejected, keeping the camera alignment"))
        if accepted:
            S = S_icp
    # Open3D's multithreaded ICP sums in a varying order (differences ~1e-15); rounding far
    # below any physical precision makes the same inputs give the same pack digest.
    S = np.round(S, 10)
    after = np.linalg.norm(align.transform_points(S, ours) - theirs, axis=1)
    out = dict(similarity=S.tolist(), scale=align.similarity_scale(S),
               centre_inliers=int(res.inliers.sum()), centre_rms=res.rms,
               centre_rms_final=float(np.sqrt((after[res.inliers] ** 2).mean())),
               icp=stages, icp_check=icp_check, sfm_digest=sfm_digest)
    tmp = path.with_suffix(".partial")
    tmp.write_text(json.dumps(out, indent=1))
    tmp.replace(path)
    return out


def regen_samples(scene: str, rec, poses: dict, stride: int, offset: int) -> list[dict]:
    """Keyviews every `stride` image index with their colmap_input top-10 sources."""
    import numpy as np

    from toolkit import views

    centres = np.array([-poses[n][:3, :3].T @ poses[n][:3, 3] for n in rec.names])
    scores = views.pair_scores(centres, rec.points, rec.tracks)
    out = []
    for i, name in enumerate(rec.names):
        idx = split_index(name)
        if idx % stride != offset % stride:
            continue
        src = views.top_sources(scores, i, NUM_SOURCES)
        if not src:
            continue
        out.append(dict(name=f"{scene}/key{idx:06d}",
                        views=[rec.names[i]] + [rec.names[j] for j in src]))
    return out


def frozen_samples(scene: str) -> list[dict]:
    from toolkit import splits

    out = []
    for s in splits.samples("tnt"):
        if s["base"] != scene:
            continue
        names = [_num_name(int(Path(v).stem) + 1) for v in s["views"]]
        out.append(dict(name=s["name"], views=names, frozen=s))
    return out


_GT: dict = {}


def gt_unit(unit: dict):
    """Work unit: one keyview's GT depth (the surfel scene is built once per process)."""
    from toolkit.gt_depth import SurfelScene, render_gt_depth

    key = unit["scene_key"]
    if _GT.get("key") != key:
        _GT.clear()
        loader = unit["loader"]
        points, crop, params = loader()
        _GT.update(key=key, scene=SurfelScene(points, params, crop=crop, progress=True))
    return render_gt_depth(_GT["scene"], unit["K"], unit["pose"], unit["size"],
                           threads=unit["threads"])


class _CloudLoader:
    """Picklable loader of the scene's cloud, crop and parameters (read only when needed)."""

    def __init__(self, ply, crop_path, params):
        self.ply, self.crop_path, self.params = str(ply), str(crop_path), params

    def __call__(self):
        from toolkit.tnt import formats

        return (formats.read_ply_points(self.ply), formats.read_crop(self.crop_path),
                self.params)


def build_scene(scene: str, args, work: Path, log) -> dict:
    import numpy as np

    from toolkit.executor import map_units
    from toolkit.gt_depth import GtDepthParams
    from toolkit.tnt import align, formats
    from toolkit.tnt.reconstruct import SfmParams, run_sfm

    raw = Path(args.raw)
    inp = scene_inputs(raw, scene)
    crop = formats.read_crop(inp["files"]["crop"])
    formats.read_trans(inp["files"]["trans"])
    log(f"{scene}: {len(inp['names'])} images")
    sfm = SfmParams(camera_model=args.camera_model, max_num_features=args.max_features,
                    matcher=args.matcher, exhaustive_max_images=args.exhaustive_max,
                    sequential_overlap=args.overlap, vocab_tree=args.vocab_tree,
                    loop_keyframes=args.loop_keyframes, final_ba=not args.no_final_ba,
                    parallel_mapping=args.parallel_mapping, threads=max(1, args.jobs))
    rec = run_sfm(inp["image_dir"], inp["names"], work / "sfm", sfm, log=log)
    log(f"  sfm: {len(rec.names)}/{len(inp['names'])} images registered, "
        f"{len(rec.points)} points")

    frozen = scene in PUBLISHED_SCENES and not args.regen
    if frozen:
        samples = frozen_samples(scene)
        needed = sorted({n for s in samples for n in s["views"]})
    else:
        needed = None
    check_registered(scene, rec.names, needed)

    cloud = None

    def get_cloud():
        nonlocal cloud
        if cloud is None:
            log(f"  reading {inp['files']['ply']}")
            cloud = formats.read_ply_points(inp["files"]["ply"])
            if not crop.contains(cloud).any():
                raise UserError(f"{inp['files']['ply']}: no GT point lies inside the crop "
                                f"volume {inp['files']['crop'].name}; wrong cloud or crop file")
        return cloud

    al = align_scene(scene, inp, rec, get_cloud, crop, args, work, log)
    cloud = None   # the GT stage reads the cloud again only if a keyview is not cached
    S = np.asarray(al["similarity"])
    poses = {n: align.apply_similarity(S, rec.pose[n]) for n in rec.names}

    if not frozen:
        samples = regen_samples(scene, rec, poses, args.keyview_stride, args.keyview_offset)
        if scene in PUBLISHED_SCENES:
            _report_regen(scene, samples, frozen_samples(scene), log)
        if not samples:
            raise UserError(f"scene {scene}: no keyview with source views "
                            f"(stride {args.keyview_stride})")
    else:
        _report_frozen_poses(scene, samples, poses, log)

    gparams = GtDepthParams(**{k: getattr(args, "gt_" + k) for k in asdict(GtDepthParams())})
    loader = _CloudLoader(inp["files"]["ply"], inp["files"]["crop"], gparams)
    units, keys = [], []
    for s in samples:
        kv = s["views"][0]
        units.append(dict(scene_key=(scene, json.dumps(gparams.to_dict(), sort_keys=True)),
                          loader=loader, K=rec.K[kv], pose=poses[kv], size=rec.size[kv],
                          threads=max(1, args.jobs)))
        keys.append(s["name"].replace("/", "_"))
    gt_dir = work / ("gt_" + _params_tag(gparams, al["similarity"], al["sfm_digest"]))
    gt = dict(units=units, keys=keys, cache_dir=gt_dir)
    # Render (or find cached) every keyview's depth now, so that a failing scene is reported
    # with the others before the pack is opened, but keep none in memory: write_pack reads
    # them back from the cache one at a time (bounded memory, as map_units guarantees).
    for _ in map_units(gt_unit, units, keys=keys, jobs=1, cache_dir=gt_dir,
                       desc=f"{scene}: GT depth"):
        pass
    _GT.clear()
    return dict(scene=scene, rec=rec, poses=poses, samples=samples, align=al,
                files=inp["files"], gt=gt)


def scene_depths(result: dict):
    """Yield the GT depth of each of a built scene's samples, in order, one at a time (from the
    work-unit cache build_scene filled; a damaged entry is rendered again)."""
    from toolkit.executor import map_units

    gt = result["gt"]
    try:
        yield from map_units(gt_unit, gt["units"], keys=gt["keys"], jobs=1,
                             cache_dir=gt["cache_dir"], desc=f"{result['scene']}: read GT depth")
    finally:
        _GT.clear()


def _params_tag(params, similarity, sfm_digest) -> str:
    from toolkit.pack import json_digest

    # the builder version changes whenever the GT algorithm does: old cached keyviews go stale
    return json_digest({"gt": params.to_dict(), "S": similarity, "sfm": sfm_digest,
                        "version": BUILDER_VERSION})[:12]


def _report_frozen_poses(scene, samples, poses, log) -> None:
    import numpy as np

    from toolkit.tnt import align

    errs = []
    for s in samples:
        fz = s["frozen"]
        for name, P in zip(s["views"][:1], fz["poses"][:1]):
            errs.append(align.pose_errors(poses[name], np.asarray(P)))
    if errs:
        e = np.array(errs)
        log(f"  keyview poses vs the frozen split: median centre {np.median(e[:, 0]):.3f} m, "
            f"max {e[:, 0].max():.3f} m; median rotation {np.median(e[:, 1]):.3f}°, "
            f"max {e[:, 1].max():.3f}°")


def _report_regen(scene, regen, frozen, log) -> None:
    a = {s["name"]: s["views"] for s in regen}
    b = {s["name"]: s["views"] for s in frozen}
    only_new, only_old = sorted(set(a) - set(b)), sorted(set(b) - set(a))
    same = [n for n in a if n in b]
    src_overlap = [len(set(a[n][1:]) & set(b[n][1:])) for n in same]
    log(f"  regen vs frozen: {len(same)} keyviews in both, {len(only_new)} new "
        f"({', '.join(only_new[:5])}), {len(only_old)} dropped ({', '.join(only_old[:5])}); "
        f"shared sources per keyview: "
        + (f"mean {sum(src_overlap) / len(src_overlap):.1f}/10" if same else "n/a"))


# ---------------------------------------------------------------------------------------------
# pack


def write_pack(results: list[dict], out: Path, split: str, params: dict) -> Path:
    from tqdm import tqdm

    from toolkit import splits
    from toolkit.pack import PackWriter, file_sha256

    path = out / f"tnt.{split}.h5"
    checksums = {}
    for r in results:
        for k, f in sorted(r["files"].items()):
            checksums[f"{r['scene']}/{f.name}"] = file_sha256(f)
    with PackWriter(path, dataset="tnt", split=split, builder="tnt",
                    builder_version=BUILDER_VERSION, builder_params=params,
                    split_digest=splits.digest("tnt") if split == "robustmvd" else "",
                    source_checksums=checksums) as w:
        total = sum(len(r["samples"]) for r in results)
        bar = tqdm(total=total, desc="pack", unit="sample", dynamic_ncols=True)
        for r in results:
            rec, scene = r["rec"], r["scene"]
            with contextlib.closing(scene_depths(r)) as depths:
                for s, depth in zip(r["samples"], depths):
                    ids = []
                    for name in s["views"]:
                        vid = f"{scene}/images/{split_index(name):08d}.jpg"
                        if not w.has_view(vid):
                            data = (Path(rec.image_dir) / name).read_bytes()
                            w.add_view(vid, K=rec.K[name], pose=r["poses"][name], encoded=data,
                                       source_id=f"{scene}/{name}")
                        ids.append(vid)
                    w.add_sample(s["name"], ids, 0, depth)
                    del depth      # hold no depth map while the next one is read
                    bar.update(1)
        bar.close()
    return path


def check_arguments(args) -> None:
    """Options out of range fail before any (hours-long) reconstruction starts."""
    from toolkit.gt_depth import GtDepthParams
    from toolkit.tnt import align

    if args.scheduler:
        raise UserError("--scheduler: the tnt builder runs on one machine (use --jobs for "
                        "threads)")
    for opt, value, lo in (("--jobs", args.jobs, 1), ("--keyview-stride", args.keyview_stride, 1),
                           ("--keyview-offset", args.keyview_offset, 0),
                           ("--max-features", args.max_features, 1),
                           ("--exhaustive-max", args.exhaustive_max, 2),
                           ("--overlap", args.overlap, 1),
                           ("--loop-keyframes", args.loop_keyframes, 0)):
        if value < lo:
            raise UserError(f"{opt} {value}: must be >= {lo}")
    for opt, value in (("--ransac-threshold", args.ransac_threshold),
                       ("--icp-max-rms-growth", args.icp_max_rms_growth),
                       ("--icp-max-rotation-sigmas", args.icp_max_rotation_sigmas),
                       ("--tau", 1.0 if args.tau is None else args.tau)):
        if not value > 0:
            raise UserError(f"{opt} {value}: must be > 0")
    if args.scenes and len(set(args.scenes)) != len(args.scenes):
        raise UserError(f"--scenes {' '.join(args.scenes)}: a scene is named twice")
    if args.vocab_tree and not Path(args.vocab_tree).is_file():
        raise UserError(f"--vocab-tree {args.vocab_tree}: file not found")
    GtDepthParams(**{k: getattr(args, "gt_" + k) for k in asdict(GtDepthParams())}).check()
    if not args.no_icp and args.tau is None:
        unknown = [s for s in (args.scenes or PUBLISHED_SCENES) if s not in align.SCENE_TAU]
        if unknown:
            raise UserError(f"--scenes {' '.join(unknown)}: no ICP voxel size τ known for "
                            f"{'this scene' if len(unknown) == 1 else 'these scenes'}; pass "
                            "--tau METRES (or --no-icp)")


def run(args) -> int:
    from toolkit.gt_depth import GtDepthParams

    out = Path(args.out)
    work = Path(args.work_dir) if args.work_dir else out / ".work" / "tnt"
    scenes = args.scenes or list(PUBLISHED_SCENES)
    if not Path(args.raw).is_dir():
        raise UserError(f"{args.raw}: --raw folder not found")
    check_arguments(args)

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    results, failures = [], {}
    for scene in scenes:
        try:
            results.append(build_scene(scene, args, work / scene, log))
        except UserError as e:
            failures[scene] = str(e)
            log(f"{scene}: FAILED: {e}")
    if failures:
        raise UserError(f"{len(failures)} of {len(scenes)} scenes failed "
                        f"({'; '.join(f'{k}: {v}' for k, v in failures.items())}); finished "
                        f"stages are kept in {work}, fix the input and rerun to resume")
    if args.regen or any(s not in PUBLISHED_SCENES for s in scenes):
        split = "regen"
    elif set(scenes) != set(PUBLISHED_SCENES):
        split = "robustmvd-subset"      # frozen samples of some of the scenes
    else:
        split = "robustmvd"
    params = dict(scenes=scenes, regen=bool(args.regen), keyview_stride=args.keyview_stride,
                  keyview_offset=args.keyview_offset, camera_model=args.camera_model,
                  max_features=args.max_features, matcher=args.matcher,
                  exhaustive_max=args.exhaustive_max, overlap=args.overlap,
                  loop_keyframes=args.loop_keyframes, final_ba=not args.no_final_ba,
                  parallel_mapping=bool(args.parallel_mapping),
                  tau=args.tau, ransac_threshold=args.ransac_threshold, icp=not args.no_icp,
                  icp_max_rms_growth=args.icp_max_rms_growth,
                  icp_max_rotation_sigmas=args.icp_max_rotation_sigmas,
                  rotation_refinement=not args.no_rotation_refinement,
                  gt={k: getattr(args, "gt_" + k) for k in asdict(GtDepthParams())})
    path = write_pack(results, out, split, params)
    log(f"wrote {path} ({sum(len(r['samples']) for r in results)} samples)")
    return 0
