"""Runs a builder's independent work units (scene, sequence, sample) and yields their results in
submission order, so the pack a builder writes does not depend on how the units were run.

Backends: in-process (jobs=1), a process pool (jobs>1), or a Dask cluster (scheduler address).
With `cache_dir`, each finished unit's result is pickled there (atomically) and reused on the
next run: an interrupted build resumes where it stopped.
"""
from __future__ import annotations

import os
import pickle
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from tqdm import tqdm


def _cache_path(cache_dir: Path, key: str) -> Path:
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in key)
    return cache_dir / f"{safe}.pkl"


def _load_cached(path: Path):
    try:
        with open(path, "rb") as f:
            return True, pickle.load(f)
    except (OSError, EOFError, pickle.UnpicklingError):
        return False, None


def _store(path: Path, value: Any) -> None:
    tmp = path.with_name(path.name + f".{os.getpid()}.partial")
    with open(tmp, "wb") as f:
        pickle.dump(value, f, protocol=pickle.HIGHEST_PROTOCOL)
    os.replace(tmp, path)


def map_units(fn: Callable[[Any], Any], units: Sequence[Any], *, keys: Sequence[str] | None = None,
              jobs: int = 1, scheduler: str | None = None, cache_dir: str | Path | None = None,
              desc: str = "units", max_in_flight: int | None = None) -> Iterator[Any]:
    """Yield fn(unit) for every unit, in order. `fn` must be a picklable top-level function.

    At most `max_in_flight` units are submitted ahead of the one being collected (default
    2·jobs; on a Dask cluster at least twice its thread count), so memory stays bounded."""
    units = list(units)
    keys = list(keys) if keys is not None else [str(i) for i in range(len(units))]
    if len(keys) != len(units):
        raise ValueError("keys and units differ in length")
    cache = Path(cache_dir) if cache_dir is not None else None
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)

    bar = tqdm(total=len(units), desc=desc, unit="unit", dynamic_ncols=True)
    cached: dict[int, Any] = {}
    todo: list[int] = []
    for i, k in enumerate(keys):
        if cache is not None:
            ok, value = _load_cached(_cache_path(cache, k))
            if ok:
                cached[i] = value
                continue
        todo.append(i)

    def finished(i: int, value: Any) -> Any:
        if cache is not None:
            _store(_cache_path(cache, keys[i]), value)
        return value

    try:
        if scheduler:
            results = _run_dask(fn, units, todo, scheduler, max_in_flight or 2 * jobs)
        elif jobs > 1 and len(todo) > 1:
            results = _run_pool(fn, units, todo, jobs, max_in_flight or 2 * jobs)
        else:
            results = ((i, fn(units[i])) for i in todo)
        pending = iter(results)
        for i in range(len(units)):
            if i in cached:
                value = cached.pop(i)
            else:
                j, value = next(pending)
                assert j == i, "executor returned results out of order"
                value = finished(i, value)
            bar.update(1)
            yield value
    finally:
        bar.close()


def drop_cached(cache_dir: str | Path, keys: Sequence[str], *, remove_empty_parent: bool = False
                ) -> None:
    """After a successful build: delete these units' cache entries, then the cache folder (and
    its parent, with remove_empty_parent) if nothing else is left in it."""
    cache = Path(cache_dir)
    for k in keys:
        _cache_path(cache, k).unlink(missing_ok=True)
    for d in (cache, cache.parent) if remove_empty_parent else (cache,):
        try:
            d.rmdir()   # only when empty
        except OSError:
            break


def _windowed(submit, units, todo, window) -> Iterator[tuple[int, Any]]:
    """Submit units in order, at most `window` ahead of the one being collected (bounded
    memory), and yield (index, result) in submission order."""
    futures: dict[int, Any] = {}
    next_submit = 0
    for i in todo:
        while next_submit < len(todo) and len(futures) < window:
            j = todo[next_submit]
            futures[j] = submit(units[j])
            next_submit += 1
        yield i, futures.pop(i).result()


def _run_pool(fn, units, todo, jobs, window) -> Iterator[tuple[int, Any]]:
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        yield from _windowed(lambda u: pool.submit(fn, u), units, todo, window)


def _run_dask(fn, units, todo, scheduler, window) -> Iterator[tuple[int, Any]]:
    from dask.distributed import Client

    with Client(scheduler) as client:
        # the window is at least the cluster's thread count, so that every worker stays busy
        window = max(window, sum(client.nthreads().values()) * 2)
        yield from _windowed(lambda u: client.submit(fn, u, pure=False), units, todo, window)
