"""Run a function over consecutive chunks of a long array on a small thread pool.

The per-point work of the GT builders (k-d tree queries, numpy gathers and arithmetic on
chunks of 64k-1M points) releases the GIL, so two threads use two cores. Each call of
fn(start, end) writes its own slice of preallocated outputs, so the results are the same,
bit for bit, whatever the number of threads or the order in which chunks finish.
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor, as_completed
from typing import Callable


def default_threads() -> int:
    return os.cpu_count() or 1


def chunk_bounds(n: int, chunk: int, threads: int = 1) -> list[tuple[int, int]]:
    """(start, end) pairs covering range(n): chunks of at most `chunk`, and at least two per
    thread when n allows (so both threads have work until the end)."""
    if n <= 0:
        return []
    size = max(1, min(chunk, -(-n // (2 * max(1, threads)))))
    return [(s, min(n, s + size)) for s in range(0, n, size)]


def for_chunks(fn: Callable[[int, int], None], n: int, chunk: int, threads: int = 1,
               desc: str | None = None) -> None:
    """fn(start, end) for every chunk of range(n), up to `threads` at once; a tqdm bar over the
    chunks when desc is given. The first exception is raised (pending chunks are cancelled)."""
    bounds = chunk_bounds(n, chunk, threads)
    bar = None
    if desc:
        from tqdm import tqdm
        bar = tqdm(total=len(bounds), desc=desc, unit="chunk", dynamic_ncols=True)
    try:
        if threads <= 1 or len(bounds) <= 1:
            for s, e in bounds:
                fn(s, e)
                if bar is not None:
                    bar.update()
            return
        ex = ThreadPoolExecutor(min(threads, len(bounds)), thread_name_prefix="chunks")
        try:
            futures = [ex.submit(fn, s, e) for s, e in bounds]
            for f in as_completed(futures):
                f.result()
                if bar is not None:
                    bar.update()
        finally:
            ex.shutdown(wait=True, cancel_futures=True)
    finally:
        if bar is not None:
            bar.close()
