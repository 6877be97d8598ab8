"""Compare a regenerated sample list with a frozen split (names, views, keyview index).

Samples are matched by (name, occurrence): the ScanNet list names two keyframes twice (same
keyframe, different far source view), so a name alone is not a key.
"""
from __future__ import annotations


def _keyed(samples: list[dict]) -> dict[tuple[str, int], dict]:
    seen: dict[str, int] = {}
    out = {}
    for s in samples:
        n = seen.get(s["name"], 0)
        seen[s["name"]] = n + 1
        out[(s["name"], n)] = s
    return out


def _label(key: tuple[str, int]) -> str:
    return key[0] if key[1] == 0 else f"{key[0]} (occurrence {key[1] + 1})"


def compare(frozen: list[dict], regenerated: list[dict]) -> list[str]:
    """Human-readable differences; empty when names, views and keyview_idx all agree."""
    diffs: list[str] = []
    fro, reg = _keyed(frozen), _keyed(regenerated)
    missing = [_label(k) for k in fro if k not in reg]
    extra = [_label(k) for k in reg if k not in fro]
    if missing:
        diffs.append(f"{len(missing)} frozen sample(s) not regenerated: {', '.join(missing[:5])}"
                     + (" ..." if len(missing) > 5 else ""))
    if extra:
        diffs.append(f"{len(extra)} regenerated sample(s) not in the frozen split: "
                     f"{', '.join(extra[:5])}" + (" ..." if len(extra) > 5 else ""))
    for key, f in fro.items():
        r = reg.get(key)
        if r is None:
            continue
        if list(r.get("views", [])) != list(f["views"]):
            diffs.append(f"{_label(key)}: views differ: frozen {f['views']} vs regenerated "
                         f"{r.get('views')}")
        if int(r.get("keyview_idx", -1)) != int(f["keyview_idx"]):
            diffs.append(f"{_label(key)}: keyview_idx frozen {f['keyview_idx']} vs regenerated "
                         f"{r.get('keyview_idx')}")
    if not missing and not extra and [s["name"] for s in frozen] != [s["name"] for s in regenerated]:
        diffs.append("same samples but in a different order")
    return diffs
