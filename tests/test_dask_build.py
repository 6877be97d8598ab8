"""Builders on a Dask cluster give the same pack as a local build."""
import pytest

from toolkit.cli import main
from toolkit.pack import Pack


def _build(out, *extra):
    assert main(["build", "staticthings", "--split", "test", "--sequences", "2", "--size", "54x96",
                 "--out", str(out), *extra]) == 0
    return out / "staticthings.test.h5"


def test_staticthings_on_dask_matches_local_build(tmp_path):
    distributed = pytest.importorskip("distributed")
    local = _build(tmp_path / "local")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        remote = _build(tmp_path / "dask", "--scheduler", cluster.scheduler_address)
    with Pack(local) as a, Pack(remote) as b:
        assert len(a) == 2
        assert a.content_digest == b.content_digest
