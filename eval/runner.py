"""Running a model over benchmark packs with the published protocol (docs/eval.md).

Per sample: prepare the model inputs (resize to the test set's input size, intrinsics scaled),
order the source views (quasi-optimal or nearest), run the model on growing view sets, score each
prediction (nearest upsampling to the GT resolution, alignment, clipping to [0.1, 100] m,
absrel / inliers / density), keep the best set, and compute the sparsification curves and AUSE
on the best set's prediction. Model outputs are cached per (sample, view set) (eval/cache.py).
"""
from __future__ import annotations

import math
import resource
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from eval import metrics as M
from eval import views as V
from eval.alignment import ALIGNMENTS, align
from eval.cache import PredictionCache
from eval.sparsification import sparsification
from toolkit.errors import UserError
from toolkit.pack import Pack

CLIP = (0.1, 100.0)
DEFAULT_DEPTH_RANGE = (0.2, 100.0)   # the paper's range for models that need one (absolute setting)

# Published input sizes (H, W) per dataset; others: stored size rounded to multiples of 64.
DEFAULT_INPUT_SIZES = {
    "kitti": (384, 1280),
    "scannet": (448, 640),
    "eth3d": (768, 1152),
    "dtu": (896, 1216),
    "tnt": (704, 1280),
    "tanks_and_temples": (704, 1280),
}

SETTINGS = {
    # name: (inputs the setting provides, default alignment, whether it provides a depth range)
    "absolute": (frozenset({"images", "intrinsics", "poses"}), "none"),
    "mvs": (frozenset({"images", "intrinsics", "poses", "depth_range"}), "none"),
    "dfv": (frozenset({"images", "intrinsics"}), "median"),
}


@dataclass
class Options:
    setting: str = "absolute"
    inputs: frozenset | None = None           # override what the setting provides
    alignment: str | None = None              # override the setting's alignment
    views: str = "quasi-optimal"
    max_source_views: int | None = None
    input_sizes: dict = field(default_factory=dict)   # test set or dataset name -> (H, W)
    samples: int | None = None
    qualitatives: int = 2
    burn_in: int = 3                          # model calls per test set excluded from timing
    sparse: bool | None = None                # None: the model's `sparse` attribute
    uncertainty: bool = True
    rerun: bool = False                       # ignore cached predictions

    def __post_init__(self):
        if self.setting not in SETTINGS:
            raise UserError(f"--setting {self.setting!r}: expected one of {', '.join(SETTINGS)}")
        if self.alignment is not None and self.alignment not in ALIGNMENTS:
            raise UserError(f"--alignment {self.alignment!r}: expected one of {', '.join(ALIGNMENTS)}")
        if self.views not in V.ORDERINGS:
            raise UserError(f"--views {self.views!r}: expected one of {', '.join(V.ORDERINGS)}")
        if self.max_source_views is not None and self.max_source_views < 0:
            raise UserError(f"--max-source-views must be 0 (keyview only) or more, got {self.max_source_views}")
        if self.samples is not None and self.samples < 1:
            raise UserError(f"--samples must be at least 1, got {self.samples}")
        from eval.models import INPUTS
        if self.inputs is not None and not set(self.inputs) <= INPUTS:
            raise UserError(f"--inputs: expected a subset of {sorted(INPUTS)}, got {sorted(self.inputs)}")

    @property
    def provided(self) -> frozenset:
        base = SETTINGS[self.setting][0] if self.inputs is None else frozenset(self.inputs)
        return base | {"images"}

    @property
    def align(self) -> str:
        return self.alignment or SETTINGS[self.setting][1]


class ModelOutputError(Exception):
    """A model call whose result cannot be scored; the message is the recorded reason."""


# ---------------------------------------------------------------------------------------------
# input preparation


def default_input_size(dataset: str, stored_hw: tuple[int, int]) -> tuple[int, int]:
    if dataset in DEFAULT_INPUT_SIZES:
        return DEFAULT_INPUT_SIZES[dataset]
    return tuple(max(64, int(round(s / 64)) * 64) for s in stored_hw)


def resize_view(image: np.ndarray, K: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Image resized to `size` (area filter when shrinking, bilinear when enlarging) and K for
    it. Pixel centres are at integer coordinates, so x' = (x + 0.5)·sx - 0.5."""
    h, w = image.shape[:2]
    H, W = size
    if (h, w) == (H, W):
        return image, K.copy()
    interp = cv2.INTER_AREA if H * W < h * w else cv2.INTER_LINEAR
    out = cv2.resize(image, (W, H), interpolation=interp)
    sx, sy = W / w, H / h
    K2 = K.astype(np.float64).copy()
    K2[0, :] *= sx
    K2[1, :] *= sy
    K2[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K2[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return out, K2


def upsample_nearest(arr: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Nearest neighbour with pixel-centre alignment: output pixel i takes input pixel
    floor((i + 0.5)·in/out), like skimage.transform.resize(order=0) in the reference.
    (OpenCV's INTER_NEAREST_EXACT rounds the exact half-way cases the other way.)"""
    h, w = arr.shape
    H, W = size
    if (h, w) == (H, W):
        return arr
    rows = np.minimum(((np.arange(H) + 0.5) * (h / H)).astype(np.intp), h - 1)
    cols = np.minimum(((np.arange(W) + 0.5) * (w / W)).astype(np.intp), w - 1)
    return np.take(np.take(arr, rows, axis=0), cols, axis=1)


def _to_numpy(x, what: str) -> np.ndarray:
    if hasattr(x, "detach"):                      # a torch tensor
        x = x.detach().cpu().numpy()
    try:
        return np.asarray(x, dtype=np.float32)
    except (TypeError, ValueError) as e:
        raise ModelOutputError(f"{what} is not a numeric array ({type(x).__name__}: {e})") from None


def check_output(out, input_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray | None, str | None]:
    """(depth, uncertainty or None, note about a dropped uncertainty) or ModelOutputError."""
    if out is None:
        raise ModelOutputError("returned nothing (None)")
    if not hasattr(out, "get") or "depth" not in out:
        raise ModelOutputError(f"returned {type(out).__name__} without a 'depth' entry")
    if out["depth"] is None:
        raise ModelOutputError("returned depth None")
    depth = _to_numpy(out["depth"], "depth")
    while depth.ndim > 2 and depth.shape[0] == 1:
        depth = depth[0]
    if depth.ndim != 2 or depth.size == 0:
        raise ModelOutputError(f"depth has shape {depth.shape}, expected h×w")
    H, W = input_hw
    h, w = depth.shape
    if abs(math.log((h / w) / (H / W))) > math.log(1.1):
        raise ModelOutputError(f"depth is {h}×{w} but the input is {H}×{W}: aspect ratio differs")
    bad = ~np.isfinite(depth)
    if bad.any():
        raise ModelOutputError(f"depth has {int(bad.sum())} NaN/inf values")
    unc, note = None, None
    if out.get("depth_uncertainty") is not None:
        unc = _to_numpy(out["depth_uncertainty"], "depth_uncertainty")
        while unc.ndim > 2 and unc.shape[0] == 1:
            unc = unc[0]
        if unc.shape != depth.shape:
            unc, note = None, f"depth_uncertainty shape {unc.shape} != depth shape {depth.shape}"
        elif not np.isfinite(unc).all():
            unc, note = None, f"depth_uncertainty has {int((~np.isfinite(unc)).sum())} NaN/inf values"
    return depth, unc, note


def _peak_rss_mib() -> float:
    kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kib / 1024.0 if sys.platform != "darwin" else kib / 2 ** 20


def _cuda():
    torch = sys.modules.get("torch")
    if torch is not None and torch.cuda.is_available() and torch.cuda.is_initialized():
        return torch
    return None


# ---------------------------------------------------------------------------------------------
# one test set


class TestSetRun:
    """Evaluates one model on one pack; `run()` returns the test set's record (JSON-able)."""

    def __init__(self, pack: Pack, model, options: Options, cache: PredictionCache,
                 qualitative_fn: Callable | None = None, progress: bool = True):
        self.pack, self.model, self.opt, self.cache = pack, model, options, cache
        self.name = pack.path.name[:-3] if pack.path.name.endswith(".h5") else pack.path.stem
        self.dataset = pack.dataset
        self.qualitative_fn = qualitative_fn
        self.progress = progress
        self.calls = 0              # real model calls made in this run (for burn-in)
        self.sparse = bool(getattr(model, "sparse", False)) if options.sparse is None else options.sparse
        wants = set(model.inputs) | {"images"}
        self.given = wants & options.provided
        self.notes: list[str] = []
        if "depth_range" in wants and "depth_range" not in options.provided:
            self.notes.append(f"model needs a depth range but setting '{options.setting}' gives none: "
                              f"it got the default {DEFAULT_DEPTH_RANGE} m")
        if "poses" in wants and "poses" not in options.provided:
            self.notes.append(f"model asks for poses but setting '{options.setting}' gives none: poses=None")
        self.input_size = self._input_size()

    def _input_size(self):
        opt, m = self.opt, self.model
        for key in (self.name, self.dataset):
            if key in opt.input_sizes:
                return tuple(opt.input_sizes[key])
        if m.input_size == "native":
            return "native"
        if m.input_size is not None:
            return tuple(int(s) for s in m.input_size)
        if len(self.pack) == 0:
            return "native"
        i0 = self.pack.sample_view_indices(0)
        stored = tuple(int(s) for s in self.pack.view_size[i0[0]])
        return default_input_size(self.dataset, stored)

    def sample_indices(self) -> list[int]:
        n = len(self.pack)
        if self.opt.samples is None or self.opt.samples >= n:
            return list(range(n))
        step = n / self.opt.samples
        return [int(i * step) for i in range(self.opt.samples)]

    # ------------------------------------------------------------------------------------------
    def run(self) -> dict:
        indices = self.sample_indices()
        q = self.opt.qualitatives
        qual = set() if q <= 0 else {indices[int(i * len(indices) / q)] for i in range(min(q, len(indices)))}
        records = []
        it = indices
        if self.progress:
            from tqdm import tqdm
            it = tqdm(indices, desc=f"{self.name}", unit="sample", leave=False, file=sys.stderr)
        for i in it:
            records.append(self.evaluate_sample(i, qualitative=i in qual))
        return {
            "name": self.name, "dataset": self.dataset, "pack": str(self.pack.path),
            "content_digest": self.pack.content_digest, "num_samples_in_pack": len(self.pack),
            "input_size": list(self.input_size) if self.input_size != "native" else "native",
            "inputs_given": sorted(self.given), "sparse": self.sparse, "notes": self.notes,
            "samples": records,
        }

    # ------------------------------------------------------------------------------------------
    def evaluate_sample(self, index: int, qualitative: bool = False) -> dict:
        pack = self.pack
        meta = pack.sample(index, images=False)
        name, kidx = meta["name"], meta["keyview_idx"]
        gt = meta["depth"]
        n_views = len(meta["view_ids"])
        rec = {"index": index, "name": name, "status": "ok", "reason": None}
        inputs_cache: dict = {}

        def inputs() -> dict:
            if not inputs_cache:
                s = pack.sample(index, images=True)
                imgs, Ks = [], []
                for img, K in zip(s["images"], s["intrinsics"]):
                    size = img.shape[:2] if self.input_size == "native" else self.input_size
                    im2, K2 = resize_view(img, K, size)
                    im2 = np.ascontiguousarray(im2)
                    im2.setflags(write=False)
                    imgs.append(im2)
                    Ks.append(K2)
                inputs_cache.update(images=imgs, intrinsics=Ks, poses=s["poses"], key_image=s["images"][kidx])
            return inputs_cache

        depth_range = None
        if "depth_range" in self.given:
            depth_range = meta["depth_range"]
            if depth_range is None:
                valid = gt[gt > 0]
                depth_range = (float(valid.min()), float(valid.max())) if valid.size else DEFAULT_DEPTH_RANGE
        elif "depth_range" in self.model.inputs:
            depth_range = DEFAULT_DEPTH_RANGE
        rec["depth_range"] = list(depth_range) if depth_range is not None else None

        def run_set(sources: list[int]) -> dict:
            views, sub_k = V.view_set(kidx, sources)
            entry = self._predict(index, meta, views, sub_k, depth_range, inputs)
            res = {"sources": list(sources), "status": entry["meta"]["status"],
                   "reason": entry["meta"].get("reason"), "runtime_s": entry["meta"].get("runtime_s"),
                   "peak_rss_mib": entry["meta"].get("peak_rss_mib"),
                   "peak_gpu_mib": entry["meta"].get("peak_gpu_mib")}
            if res["status"] == "ok":
                scored = self._score(entry, gt)
                res.update(scored["metrics"])
                res["_pred"] = scored
                if not math.isfinite(res["absrel"]):
                    res["status"], res["reason"] = "failed", "no scored pixel (no valid GT under the prediction)"
            return res

        # ordering of the source views
        pair_scores = None
        pair_results = {}
        keyview_only = self.opt.max_source_views == 0 or n_views == 1
        if self.opt.views == "quasi-optimal" and not keyview_only:
            pair_scores = {}
            best_pair = None
            for s in V.source_views(n_views, kidx):
                r = run_set([s])
                pair_results[s] = r
                pair_scores[s] = r["absrel"] if r["status"] == "ok" else float("nan")
                # keep only the best pair's prediction in memory (it is the 1-source set)
                if r["status"] == "ok" and (best_pair is None or r["absrel"] < best_pair["absrel"]):
                    if best_pair is not None:
                        best_pair.pop("_pred", None)
                    best_pair = r
                else:
                    r.pop("_pred", None)
            order = V.quasi_optimal_order(pair_scores, n_views, kidx)
        else:
            order = V.nearest_order(n_views, kidx)
        rec["source_order"] = order
        rec["pair_absrel"] = None if pair_scores is None else {str(k): v for k, v in pair_scores.items()}

        curve, best = [], None
        sets = [[]] if keyview_only else V.growing_sets(order, self.opt.max_source_views)
        for sources in sets:
            r = pair_results.get(sources[0]) if len(sources) == 1 else None
            if r is None or (r["status"] == "ok" and "_pred" not in r):
                r = run_set(sources)      # a cache hit when the pair ran already
            pred = r.pop("_pred", None)
            r["num_source_views"] = len(sources)
            curve.append(r)
            if r["status"] == "ok" and (best is None or r["absrel"] < best[0]["absrel"]):
                best = (r, pred)
        for r in pair_results.values():
            r.pop("_pred", None)
        rec["curve"] = curve
        if best is None:
            reasons = [r["reason"] for r in curve if r.get("reason")]
            rec["status"] = "failed"
            rec["reason"] = reasons[0] if reasons else "no view set could be evaluated"
            return rec
        r, pred = best
        rec["best"] = {k: r[k] for k in ("num_source_views", "sources", "absrel", "inliers103",
                                         "density", "runtime_s", "peak_rss_mib", "peak_gpu_mib")}
        rec["best"].update(pred["info"])
        rec["ause"], rec["ause_reason"], rec["sparsification"] = None, None, None
        if self.opt.uncertainty:
            if pred["uncertainty"] is None:
                rec["ause_reason"] = pred.get("unc_note") or "model gives no depth_uncertainty"
            else:
                sp = sparsification(gt, pred["depth"], pred["uncertainty"], pred["mask"])
                rec["ause"] = sp["ause"] if math.isfinite(sp["ause"]) else None
                if rec["ause"] is None:
                    rec["ause_reason"] = "too few scored pixels for a sparsification curve"
                rec["sparsification"] = {k: sp[k].tolist() for k in ("oracle", "pred", "error")}
        if qualitative and self.qualitative_fn is not None:
            self.qualitative_fn(self.name, rec, inputs()["key_image"], gt, pred)
        return rec

    # ------------------------------------------------------------------------------------------
    def _predict(self, index, meta, views, sub_k, depth_range, inputs) -> dict:
        path = self.cache.path(self.name, index, meta["name"], views)
        if not self.opt.rerun:
            hit = self.cache.load(path)
            if hit is not None:
                return hit
        inp = inputs()
        sample = {
            "images": [inp["images"][v] for v in views],
            "intrinsics": [inp["intrinsics"][v].copy() for v in views] if "intrinsics" in self.given else None,
            "poses": [inp["poses"][v].copy() for v in views] if "poses" in self.given else None,
            "keyview_idx": sub_k,
            "depth_range": depth_range,
            "name": meta["name"],
            "view_ids": [meta["view_ids"][v] for v in views],
        }
        if getattr(self.model, "needs_ground_truth", False):
            sample["gt_depth"] = meta["depth"]
        input_hw = sample["images"][sub_k].shape[:2]
        torch = _cuda()
        if torch is not None:
            torch.cuda.reset_peak_memory_stats()
        t0 = time.perf_counter()
        entry_meta = {"status": "ok", "views": views}
        out = None
        try:
            out = self.model(sample)
            if torch is not None:
                torch.cuda.synchronize()
            elapsed = time.perf_counter() - t0
            depth, unc, note = check_output(out, input_hw)
        except ModelOutputError as e:
            elapsed = time.perf_counter() - t0
            entry_meta.update(status="failed", reason=str(e))
            depth = unc = note = None
        except Exception as e:  # noqa: BLE001 - a failing model is recorded, the run goes on
            elapsed = time.perf_counter() - t0
            msg = str(e).strip().splitlines()[0] if str(e).strip() else ""
            entry_meta.update(status="failed", reason=f"raised {type(e).__name__}: {msg}"[:300])
            depth = unc = note = None
        self.calls += 1
        timed = self.calls > self.opt.burn_in
        entry_meta["runtime_s"] = elapsed if timed else None
        entry_meta["peak_rss_mib"] = _peak_rss_mib()
        entry_meta["peak_gpu_mib"] = (torch.cuda.max_memory_allocated() / 2 ** 20) if torch is not None else None
        if note:
            entry_meta["uncertainty_note"] = note
        entry = {"meta": entry_meta, "depth": depth, "depth_uncertainty": unc}
        self.cache.store(path, entry)
        return entry

    def _score(self, entry: dict, gt: np.ndarray) -> dict:
        """Upsample, align, clip, score."""
        pred = upsample_nearest(entry["depth"].astype(np.float32, copy=False), gt.shape)
        unc = entry.get("depth_uncertainty")
        if unc is not None:
            unc = upsample_nearest(unc.astype(np.float32, copy=False), gt.shape)
        present = pred != 0 if self.sparse else None
        valid = gt > 0
        pred, info = align(pred, gt, valid & present if self.sparse else valid, self.opt.align)
        pred = np.clip(pred, *CLIP).astype(np.float32, copy=False)
        if self.sparse:
            pred *= present
        mask = valid & (pred != 0) if self.sparse else valid
        m = M.depth_metrics(gt, pred, self.sparse, mask=mask)
        return {"metrics": m, "depth": pred, "uncertainty": unc, "mask": mask,
                "info": info, "unc_note": entry["meta"].get("uncertainty_note")}


# ---------------------------------------------------------------------------------------------
# aggregation


def _mean(values) -> float | None:
    v = [x for x in values if x is not None and math.isfinite(x)]
    return float(np.mean(v)) if v else None


def summarise_test_set(ts: dict) -> dict:
    ok = [r for r in ts["samples"] if r["status"] == "ok"]
    failed = [r for r in ts["samples"] if r["status"] != "ok"]
    summary = {
        "num_samples": len(ts["samples"]), "num_ok": len(ok), "num_failed": len(failed),
        "absrel": _mean(r["best"]["absrel"] for r in ok),
        "inliers103": _mean(r["best"]["inliers103"] for r in ok),
        "density": _mean(r["best"]["density"] for r in ok),
        "num_source_views": _mean(r["best"]["num_source_views"] for r in ok),
        "ause": _mean(r.get("ause") for r in ok),
        "num_ause": sum(1 for r in ok if r.get("ause") is not None),
        "runtime_s": _mean(r["best"]["runtime_s"] for r in ok),
        "peak_rss_mib": max((r["best"]["peak_rss_mib"] or 0 for r in ok), default=None),
        "peak_gpu_mib": max((r["best"]["peak_gpu_mib"] for r in ok if r["best"]["peak_gpu_mib"] is not None),
                            default=None),
    }
    scales = [r["best"].get("scale") for r in ok]
    if any(s is not None for s in scales):
        summary["scale"] = _mean(scales)
    per_views = []
    max_k = max((len(r.get("curve", [])) for r in ts["samples"]), default=0)
    for k in range(1, max_k + 1):
        rows = [r["curve"][k - 1] for r in ts["samples"] if len(r.get("curve", [])) >= k]
        good = [c for c in rows if c["status"] == "ok"]
        per_views.append({"num_source_views": k, "num_ok": len(good), "num_failed": len(rows) - len(good),
                          "absrel": _mean(c["absrel"] for c in good),
                          "inliers103": _mean(c["inliers103"] for c in good),
                          "density": _mean(c["density"] for c in good),
                          "runtime_s": _mean(c["runtime_s"] for c in good)})
    summary["per_num_views"] = per_views
    curves = [r["sparsification"] for r in ok if r.get("sparsification") and r.get("ause") is not None]
    summary["sparsification"] = None if not curves else {
        k: np.mean([c[k] for c in curves], axis=0).tolist() for k in ("oracle", "pred", "error")}
    return summary


def average_over_test_sets(summaries: list[dict]) -> dict:
    keys = ("absrel", "inliers103", "density", "ause", "runtime_s")
    out = {}
    for k in keys:
        vals = [s[k] for s in summaries]
        # an average over only some test sets would not be comparable: None unless all have it
        out[k] = float(np.mean(vals)) if vals and all(v is not None for v in vals) else None
    out["num_test_sets"] = len(summaries)
    return out


def evaluate(packs: list[Pack], model, options: Options, out_dir: str | Path | None,
             model_info: dict, qualitative_fn: Callable | None = None, progress: bool = True) -> dict:
    """Evaluate `model` on every pack; returns the full results dict (see eval/report.py)."""
    cache_config = {"model": model_info, "model_name": model.name, "inputs": sorted(options.provided),
                    "input_sizes": {k: list(v) for k, v in options.input_sizes.items()}}
    cache_root = Path(out_dir) / "cache" if out_dir is not None else Path(".")
    cache = PredictionCache(cache_root, cache_config, enabled=out_dir is not None)
    test_sets = []
    for pack in packs:
        ts = TestSetRun(pack, model, options, cache, qualitative_fn=qualitative_fn, progress=progress).run()
        ts["summary"] = summarise_test_set(ts)
        test_sets.append(ts)
    notes = sorted({n for ts in test_sets for n in ts["notes"]})
    return {
        "format": "rmvdkit-eval-results/1",
        "model": {**model_info, "name": model.name, "inputs": sorted(model.inputs),
                  "input_size": list(model.input_size) if isinstance(model.input_size, tuple)
                  else model.input_size},
        "settings": {"setting": options.setting, "inputs_provided": sorted(options.provided),
                     "alignment": options.align, "views": options.views,
                     "max_source_views": options.max_source_views, "samples": options.samples,
                     "burn_in_calls": options.burn_in, "clip": list(CLIP),
                     "input_sizes": {k: list(v) for k, v in options.input_sizes.items()},
                     "cache_key": cache.key},
        "notes": notes,
        "test_sets": test_sets,
        "average": average_over_test_sets([ts["summary"] for ts in test_sets]),
    }
