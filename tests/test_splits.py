"""Frozen splits: counts, digests, the same content as the reference, and `toolkit splits`."""
from __future__ import annotations

import hashlib
import json
import sys
import types

import pytest
from _foundation_helpers import SHARED

from toolkit import splits
from toolkit.cli import main
from toolkit.splits.regen_common import compare

COUNTS = {"kitti": 93, "scannet": 200, "eth3d": 104, "dtu": 110, "tnt": 69}
# The splits' identities (packs store them as split_digest): pinned here, so that changing a
# frozen file and re-recording index.json together still fails.
DIGESTS = {
    "kitti": "a24f290048cca4b31e8dfecbc1f10b12bce90afc4cf2b2a53b94253effc3a28a",
    "scannet": "32f787c02b263a900bfe0746da7fed8c05f59e9d4d32e2d3e3197beae55e052f",
    "eth3d": "5e0007e0b8aff8ec2af2919415c014901fa8efe22a537d3af022ce5ee249cb74",
    "dtu": "6be4c7c4ae2b087c03631a260d7f0c34415026f87e3b47e60ab24f2abc8e7eda",
    "tnt": "36da87609546d27fce2318b77ef86c1b737b6e8a9aa1a0c1d2c6524601df42f2",
}
VIEWS = {"kitti": (21, 10), "scannet": (8, 3), "eth3d": (11, 0), "dtu": (11, 0), "tnt": (11, 0)}
REFERENCE_FILES = {"kitti": "kitti.json", "scannet": "scannet.json", "eth3d": "eth3d.json",
                   "dtu": "dtu.json", "tnt": "tanks_and_temples.json"}


@pytest.mark.parametrize("name", sorted(COUNTS))
def test_counts_digests_and_shape(name):
    data = splits.load(name)
    assert len(data["samples"]) == data["num_samples"] == COUNTS[name]
    # the recorded digest is the file's SHA-256 (load() refuses a modified file)
    assert splits.digest(name) == hashlib.sha256(splits.path(name).read_bytes()).hexdigest()
    assert splits.digest(name) == DIGESTS[name]
    n_views, kv = VIEWS[name]
    names = [s["name"] for s in data["samples"]]
    dupes = sorted({n for n in names if names.count(n) > 1})
    # ScanNet lists two keyframes twice (different far source view); names are not unique there
    assert dupes == (["scene0664_00_frame-001326", "scene0705_00_frame-000261"]
                     if name == "scannet" else [])
    for s in data["samples"]:
        assert len(s["views"]) == n_views and s["keyview_idx"] == kv
        assert len(s["intrinsics"]) == len(s["poses"]) == n_views
        assert all(len(T) == 4 and T[3] == [0, 0, 0, 1] for T in s["poses"])


@pytest.mark.parametrize("name", sorted(COUNTS))
def test_same_content_as_reference(name):
    ref = SHARED / "reference" / "splits" / REFERENCE_FILES[name]
    if not ref.is_file():
        pytest.skip(f"reference splits not present: {ref}")
    ours = splits.samples(name)
    theirs = json.loads(ref.read_text())["samples"]
    keys = ("name", "views", "keyview_idx", "depth", "intrinsics", "poses")
    assert [{k: s.get(k) for k in keys} for s in ours] == [{k: s.get(k) for k in keys} for s in theirs]


def test_modified_split_is_refused(tmp_path, monkeypatch):
    data = tmp_path / "data"
    data.mkdir()
    for f in splits.DATA.iterdir():
        (data / f.name).write_bytes(f.read_bytes())
    (data / "dtu.json").write_text((data / "dtu.json").read_text().replace("scan1", "scan9", 1))
    monkeypatch.setattr(splits, "DATA", data)
    splits.load.cache_clear()
    try:
        with pytest.raises(ValueError, match="does not match index.json"):
            splits.load("dtu")
    finally:
        splits.load.cache_clear()


def test_compare_reports_differences():
    frozen = [{"name": "a", "views": ["1", "2"], "keyview_idx": 0},
              {"name": "b", "views": ["3", "4"], "keyview_idx": 1}]
    assert compare(frozen, [dict(s) for s in frozen]) == []
    changed = [dict(frozen[0], views=["1", "5"]), dict(frozen[1], keyview_idx=0),
               {"name": "c", "views": [], "keyview_idx": 0}]
    diffs = compare(frozen, changed)
    assert any("1 regenerated sample(s) not in the frozen split: c" in d for d in diffs)
    assert any(d.startswith("a: views differ") for d in diffs)
    assert any(d.startswith("b: keyview_idx frozen 1") for d in diffs)
    assert compare(frozen, frozen[::-1]) == ["same samples but in a different order"]
    scannet = splits.samples("scannet")   # duplicate names are matched by occurrence
    assert compare(scannet, [dict(s) for s in scannet]) == []
    swapped = [dict(s) for s in scannet]
    swapped[36], swapped[88] = swapped[88], swapped[36]
    assert any("scene0664_00_frame-001326: views differ" in d for d in compare(scannet, swapped))


def test_splits_list_and_show(capsys):
    assert main(["splits", "list"]) == 0
    out = capsys.readouterr().out
    for name, n in COUNTS.items():
        assert f"{name:8} {n:7d}  {splits.digest(name)}" in out
    assert main(["splits", "show", "scannet"]) == 0
    out = capsys.readouterr().out
    assert "scannet: 200 samples, views per sample [8], keyview_idx [3]" in out
    assert "scene0688_00_frame-000346" in out
    assert main(["splits", "show", "kitti", "--sample", "0"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s == splits.samples("kitti")[0]
    assert main(["splits", "show", "nope"]) == 1
    assert "unknown split 'nope'" in capsys.readouterr().err


def test_regen_compares_and_check_fails(monkeypatch, capsys):
    frozen = splits.samples("dtu")
    mod = types.ModuleType("toolkit.dtu.split")
    seen = {}

    def regenerate(raw_dir):
        seen["raw"] = raw_dir
        out = [dict(s) for s in frozen]
        if raw_dir is not None:
            out[3] = dict(out[3], keyview_idx=5)
        return out

    mod.regenerate = regenerate
    monkeypatch.setitem(sys.modules, "toolkit.dtu.split", mod)
    assert main(["splits", "regen", "dtu", "--check"]) == 0
    assert "identical to the frozen split" in capsys.readouterr().out and seen["raw"] is None
    assert main(["splits", "regen", "dtu", "--raw", "/x"]) == 0      # differences, no --check
    assert main(["splits", "regen", "dtu", "--raw", "/x", "--check"]) == 1
    out = capsys.readouterr().out
    assert f"{frozen[3]['name']}: keyview_idx frozen 0 vs regenerated 5" in out
    assert str(seen["raw"]) == "/x"


def test_regen_without_module_is_a_clear_error(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "toolkit.eth3d.split", None)   # import fails as if absent
    assert main(["splits", "regen", "eth3d"]) == 1
    err = capsys.readouterr().err
    assert "no regeneration available (toolkit.eth3d.split does not exist)" in err
