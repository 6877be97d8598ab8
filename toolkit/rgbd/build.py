"""`toolkit build rgbd`: a folder of posed RGB-D frames -> OUT/<name>.test.h5.

One sample per keyframe (every --keyframe-step frames), with source views at the given frame
offsets; keyframes whose views fall outside the sequence (or have no valid pose) are skipped and
counted. Work units are frames (read + check image and depth), run through map_units and fed in
order to one PackWriter, so the pack does not depend on how units ran.
"""
from __future__ import annotations

import argparse
import hashlib
import re
from pathlib import Path

from toolkit.errors import UserError

DESCRIPTION = ("pack a folder of posed RGB-D frames (images, uint16-mm or float depth, "
               "camera-to-world poses, K; ScanNet-export layout or poses.txt variant)")
BUILDER_VERSION = "1"


def _offsets(text: str) -> list[int]:
    try:
        vals = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"offsets must be comma-separated integers, got {text!r}")
    if not vals or 0 in vals or len(set(vals)) != len(vals):
        raise argparse.ArgumentTypeError("offsets must be distinct, non-zero integers, e.g. -9,-6,-3,3,6,9")
    return sorted(vals)


def add_arguments(p: argparse.ArgumentParser) -> None:
    # Let "--offsets -9,-6,-3,3,6,9" parse: argparse takes "-9,..." for an option unless it looks
    # like a negative number to this parser (which has no options that look like numbers).
    if hasattr(p, "_negative_number_matcher"):
        p._negative_number_matcher = re.compile(r"^-\d[\d,\-]*$|^-\d*\.\d+$")
    p.add_argument("--raw", required=True, metavar="DIR",
                   help="the RGB-D folder: color/ or images/, depth/, pose/<i>.txt or poses.txt "
                        "(camera-to-world), K.txt or intrinsic/intrinsic_color.txt")
    p.add_argument("--name", default="rgbd",
                   help="dataset name: the pack is OUT/NAME.test.h5 (default: %(default)s)")
    p.add_argument("--offsets", type=_offsets, default=_offsets("-9,-6,-3,3,6,9"), metavar="LIST",
                   help="frame offsets of the source views relative to the keyframe "
                        "(default: -9,-6,-3,3,6,9)")
    p.add_argument("--keyframe-step", type=int, default=10, metavar="N",
                   help="every N-th frame (0, N, 2N, ...) is a keyframe candidate (default: %(default)s)")
    p.add_argument("--depth-scale", type=float, default=1000.0, metavar="S",
                   help="uint16 depth values per metre (default: %(default)s, i.e. millimetres); "
                        "float depth (.npy/.pfm) is read as metres")
    p.add_argument("--view-depths", action="store_true",
                   help="also store every view's GT depth (for training splits)")


def load_frame(unit: tuple) -> dict:
    """Work unit: one frame's image (source bytes, or resized pixels) and depth in metres."""
    import cv2
    import numpy as np

    from toolkit.rgbd.layout import read_depth

    image_path, depth_path, depth_scale = unit
    image_path, depth_path = Path(image_path), Path(depth_path)
    data = image_path.read_bytes()
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise UserError(f"{image_path}: not a readable PNG/JPEG image")
    depth = read_depth(depth_path, depth_scale)
    out = {"encoded": data, "image": None, "size": img.shape[:2], "depth": depth, "scale": None}
    if depth.shape != img.shape[:2]:
        # ScanNet exports colour at 1296x968 and depth at 640x480: bring the colour to the
        # depth's size (as the benchmark does) and store the resized pixels.
        h, w = depth.shape
        H, W = img.shape[:2]
        if abs(W / H - w / h) > 0.02:
            raise UserError(f"{depth_path}: depth size {w}x{h} does not match image {image_path.name} "
                            f"({W}x{H}) and has another aspect ratio")
        small = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
        out.update(encoded=None, image=cv2.cvtColor(small, cv2.COLOR_BGR2RGB), size=(h, w),
                   scale=(w / W, h / H))
    return out


def _plan(frames, offsets: list[int], step: int):
    """Keyframes and the frame indices of their views (sorted; keyview at its place)."""
    import numpy as np

    samples, skipped = [], 0
    valid = [bool(np.isfinite(f.cam_to_world).all()) for f in frames]
    for k in range(0, len(frames), step):
        idx = sorted([k] + [k + o for o in offsets])
        if idx[0] < 0 or idx[-1] >= len(frames) or not all(valid[i] for i in idx):
            skipped += 1
            continue
        samples.append((k, idx, idx.index(k)))
    return samples, skipped


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from toolkit.executor import drop_cached, map_units
    from toolkit.pack import PackWriter, file_sha256
    from toolkit.rgbd.layout import scan

    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_-]*", args.name):
        raise UserError(f"--name {args.name!r}: use letters, digits, '_' and '-' (it names the "
                        "pack file NAME.test.h5 and its dataset attribute)")
    if args.keyframe_step < 1:
        raise UserError(f"--keyframe-step must be >= 1, got {args.keyframe_step}")
    if not args.depth_scale > 0:
        raise UserError(f"--depth-scale must be > 0, got {args.depth_scale}")
    seq = scan(args.raw)
    samples, skipped = _plan(seq.frames, args.offsets, args.keyframe_step)
    if not samples:
        raise UserError(f"{seq.root}: no keyframe has all its views (offsets {args.offsets}) inside "
                        f"the {len(seq.frames)} frames; use smaller --offsets or more frames")
    used = sorted({i for _, idx, _ in samples for i in idx})
    frames = [seq.frames[i] for i in used]

    root = seq.root
    rel = lambda p: Path(p).relative_to(root).as_posix()  # noqa: E731
    checksums = {rel(seq.K_file): file_sha256(seq.K_file)}
    for p in seq.pose_files if len(seq.pose_files) == 1 else [root / f.pose_source for f in frames]:
        checksums[rel(p)] = file_sha256(p)
    for f in frames:
        checksums[rel(f.image)] = file_sha256(f.image)
        checksums[rel(f.depth)] = file_sha256(f.depth)

    params = {"name": args.name, "offsets": args.offsets, "keyframe_step": args.keyframe_step,
              "depth_scale": args.depth_scale, "view_depths": bool(args.view_depths)}
    out = Path(args.out) / f"{args.name}.test.h5"
    work = Path(args.work_dir) if args.work_dir else Path(args.out) / ".work" / args.name
    # Cache keys depend on the raw files' content and the depth scale: a changed file is redone.
    keys = [f"{f.stem}-" + hashlib.sha256(
        f"{checksums[rel(f.image)]}{checksums[rel(f.depth)]}{args.depth_scale}".encode()
    ).hexdigest()[:16] for f in frames]
    units = [(str(f.image), str(f.depth), args.depth_scale) for f in frames]

    # Samples are written as soon as their last view is in; only their key depths wait in memory.
    pending = {}   # keyframe index -> its depth
    todo = list(samples)
    with PackWriter(out, dataset=args.name, split="test", builder="rgbd",
                    builder_version=BUILDER_VERSION, builder_params=params,
                    source_checksums=checksums) as writer:
        results = map_units(load_frame, units, keys=keys, jobs=args.jobs, scheduler=args.scheduler,
                            cache_dir=work, desc=f"rgbd {args.name} frames")
        for f, res in zip(frames, results):
            K = seq.K.copy()
            if res["scale"] is not None:
                sx, sy = res["scale"]
                # pixel centres at integer coordinates: x' = (x + 0.5) * s - 0.5
                K[0] *= sx
                K[1] *= sy
                K[0, 2] += 0.5 * sx - 0.5
                K[1, 2] += 0.5 * sy - 0.5
            world_to_cam = np.linalg.inv(f.cam_to_world)
            writer.add_view(f.stem, K=K, pose=world_to_cam,
                            encoded=res["encoded"], image=res["image"],
                            source_id=rel(f.image),
                            depth=res["depth"] if args.view_depths else None)
            if any(k == f.index for k, _, _ in todo):
                pending[f.index] = res["depth"]
            while todo and todo[0][1][-1] <= f.index:
                k, idx, kv = todo.pop(0)
                writer.add_sample(f"{args.name}-{seq.frames[k].stem}",
                                  [seq.frames[i].stem for i in idx], kv, pending.pop(k))
    # the frames are in the pack now: drop their cached copies
    drop_cached(work, keys, remove_empty_parent=not args.work_dir)
    print(f"wrote {out}: {len(samples)} samples, {len(frames)} views "
          f"({skipped} keyframe(s) skipped: views outside the {len(seq.frames)} frames or "
          f"without a valid pose); content digest {writer.content_digest}")
    return 0
