"""toolkit.executor: results in order whatever the backend, and a resumed run reuses the cache."""
import pickle

import pytest

from toolkit.executor import drop_cached, map_units


def square_and_log(unit):
    value, log_path = unit
    with open(log_path, "a") as f:
        f.write(f"{value}\n")
    return value * value


def test_in_process_and_pool_give_the_same_ordered_results(tmp_path):
    units = [(i, tmp_path / "log.txt") for i in range(12)]
    serial = list(map_units(square_and_log, units, jobs=1))
    pooled = list(map_units(square_and_log, units, jobs=2, max_in_flight=3))
    assert serial == pooled == [i * i for i in range(12)]


def test_cache_resumes_without_rerunning_finished_units(tmp_path):
    log = tmp_path / "log.txt"
    units = [(i, log) for i in range(6)]
    keys = [f"unit-{i}" for i in range(6)]
    cache = tmp_path / "cache"
    first = map_units(square_and_log, units, keys=keys, cache_dir=cache)
    assert [next(first) for _ in range(3)] == [0, 1, 4]   # "interrupted" after three units
    first.close()
    assert log.read_text().split() == ["0", "1", "2"]
    assert len(list(cache.glob("*.pkl"))) == 3
    log.write_text("")
    assert list(map_units(square_and_log, units, keys=keys, cache_dir=cache)) == [0, 1, 4, 9, 16, 25]
    assert log.read_text().split() == ["3", "4", "5"]          # only the unfinished ones ran


def test_corrupt_cache_entry_is_recomputed(tmp_path):
    log = tmp_path / "log.txt"
    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / "a.pkl").write_bytes(b"not a pickle")
    assert list(map_units(square_and_log, [(3, log)], keys=["a"], cache_dir=cache)) == [9]
    assert pickle.loads((cache / "a.pkl").read_bytes()) == 9


def test_dask_backend_matches_in_process(tmp_path):
    distributed = pytest.importorskip("distributed")
    units = [(i, tmp_path / "log.txt") for i in range(12)]
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster:
        # 12 units through a window of 4 (twice the cluster's 2 threads): submitted in batches
        result = list(map_units(square_and_log, units, scheduler=cluster.scheduler_address,
                                max_in_flight=2))
    assert result == [i * i for i in range(12)]
    assert sorted(int(x) for x in (tmp_path / "log.txt").read_text().split()) == list(range(12))


def test_mismatched_keys_are_rejected():
    with pytest.raises(ValueError):
        list(map_units(square_and_log, [(1, "x")], keys=["a", "b"]))


def test_drop_cached_removes_entries_and_empty_folders(tmp_path):
    log = tmp_path / "log.txt"
    cache = tmp_path / ".work" / "name"
    keys = ["frame 1", "frame/2"]   # characters a cache file name cannot hold as they are
    assert list(map_units(square_and_log, [(1, log), (2, log)], keys=keys, cache_dir=cache)) == [1, 4]
    (cache.parent / "other").mkdir()
    drop_cached(cache, keys[:1], remove_empty_parent=True)
    assert len(list(cache.glob("*.pkl"))) == 1          # only the named unit's entry went
    drop_cached(cache, keys, remove_empty_parent=True)
    assert not cache.exists() and (cache.parent / "other").is_dir()   # a non-empty parent stays
