"""Scale-out: the parts of a sweep sent to a Dask cluster (LocalCluster on loopback) give the
same rows as the local executor; the CLI's --scheduler reaches the same code."""
import textwrap

import pandas as pd
import pytest

from omnijax import cli, sweep
from omnijax.sweep.schema import SweepError
from sweep_files import TINY, rows

distributed = pytest.importorskip("distributed")

TINY = TINY.replace("name: tiny", "name: tiny-dask")


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp", host="127.0.0.1",
                                  dashboard_address=None) as c:
        yield c


def test_dask_rows_equal_local_rows(tmp_path, cluster, capsys):
    src = tmp_path / "tiny.yaml"
    src.write_text(textwrap.dedent(TINY))
    sw = sweep.load(src)
    local = sweep.run(sw, str(src), out=tmp_path / "local", progress=False)
    assert cli.main(["sweep", str(src), "--out", str(tmp_path / "dask"), "--scheduler", cluster.scheduler_address,
                     "--quiet"]) == 0
    assert capsys.readouterr().err.strip().startswith("results: ")
    pd.testing.assert_frame_equal(rows(tmp_path / "dask"), rows(local))
    assert sorted(p.name for p in (tmp_path / "dask" / "parts").iterdir()) == sorted(
        p.name for p in (local / "parts").iterdir())
    assert (tmp_path / "dask" / "_report.md").exists()


def test_unreachable_scheduler_is_one_clear_error():
    with pytest.raises(SweepError, match="cannot reach the Dask scheduler at 'tcp://127.0.0.1:9'"):
        sweep.DaskExecutor("tcp://127.0.0.1:9", timeout=1)
