"""Scale-out: the parts of a sweep sent to a Dask cluster (LocalCluster on loopback, one thread
per worker) give the same rows as the local executor; the CLI's --scheduler and
--scheduler-file reach the same code; workers are checked for the omnijax version."""
import json
import textwrap

import pandas as pd
import pytest
from sweep_files import TINY, rows

from omnijax import cli, sweep
from omnijax.sweep import executors
from omnijax.sweep.schema import SweepError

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
    # the same through a scheduler file (what `dask scheduler --scheduler-file` writes)
    sched = tmp_path / "sched.json"
    sched.write_text(json.dumps({"type": "Scheduler", "address": cluster.scheduler_address}))
    assert cli.main(["sweep", str(src), "--out", str(tmp_path / "file"), "--scheduler-file", str(sched),
                     "--quiet", "--retries", "1"]) == 0
    pd.testing.assert_frame_equal(rows(tmp_path / "file"), rows(local))


def test_workers_are_checked(cluster):
    ex = executors.DaskExecutor(cluster.scheduler_address, retries=3)
    try:
        assert ex.retries == 3
        seen = ex.check_workers()
        assert len(seen) == 1 and next(iter(seen.values())) == executors.worker_versions()
        assert set(ex.client.nthreads().values()) == {1}  # one thread per worker process
    finally:
        ex.close()
    with pytest.raises(SweepError, match=r"another omnijax version than this driver \(0\.1\.0\): tcp://w1: 9\.9"):
        executors.compare_versions({"tcp://w1": {"omnijax": "9.9", "jax": "0.1"}}, {"omnijax": "0.1.0", "jax": "0.1"})
    notes = executors.compare_versions({"w": {"omnijax": "0.1.0", "jax": "0.0.1"}}, {"omnijax": "0.1.0", "jax": "9"})
    assert notes == ["Dask workers run jax 0.0.1, this driver 9: rows may differ in the last digits from a local run"]


def test_unreachable_scheduler_is_one_clear_error(tmp_path):
    with pytest.raises(SweepError, match="cannot reach the Dask scheduler at 'tcp://127.0.0.1:9'"):
        sweep.DaskExecutor("tcp://127.0.0.1:9", timeout=1)
    with pytest.raises(SweepError, match="one of the two"):
        sweep.DaskExecutor()


def test_a_worker_killed_in_a_part_is_retried_to_the_same_rows(tmp_path, monkeypatch):
    """The worker process is SIGKILLed inside its first part (the task running, its rows not yet
    computed: a new worker's first part traces its rollout again, so dying later costs seconds and
    tests nothing more): its nanny starts a new worker, the scheduler gives it the part again, and
    the rows equal a local run's."""
    import os
    import signal

    for key, value in (("JAX_ENABLE_X64", "1"), ("JAX_NUMPY_RANK_PROMOTION", "raise")):
        monkeypatch.setenv(key, value)  # the workers' jax as this process's (conftest): the same programs
    src = tmp_path / "tiny.yaml"
    src.write_text(textwrap.dedent(TINY))
    sw = sweep.load(src)
    local = sweep.run(sw, str(src), out=tmp_path / "local", progress=False)
    marker = tmp_path / "killed"

    def arm():  # on the worker: its next part dies (a new worker process is not armed)
        from omnijax.sweep import executors as ex

        def run_rows(cell, draws, **kw):
            marker.write_text(json.dumps({"pid": os.getpid(), "cell": cell["cell_id"], "draws": len(draws)}))
            os.kill(os.getpid(), signal.SIGKILL)

        ex.core.run_rows = run_rows
        return os.getpid()

    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, protocol="tcp", host="127.0.0.1",
                                  dashboard_address=None) as c, distributed.Client(c) as client:
        (armed,) = client.run(arm).values()
        out = sweep.run(sw, str(src), out=tmp_path / "dask", executor=sweep.DaskExecutor(client), progress=False)
        (after,) = client.run(os.getpid).values()
    killed = json.loads(marker.read_text())
    assert killed["pid"] == armed != after and killed["cell"] == "c0000"
    pd.testing.assert_frame_equal(rows(out), rows(local))
    assert len(rows(out)) == 10
