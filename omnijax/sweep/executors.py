"""Where the parts of a sweep run: local devices (the default) or a Dask cluster.

An executor's ``map(parts)`` yields ``(part, DataFrame)`` as parts finish, in any order; the
driver (``sweep.run``) writes each one. Both call ``run_part`` on the same (cell, draws), so
they give the same rows. Dask is imported only by ``DaskExecutor``.

CPU devices: XLA makes one host device per ``--xla_force_host_platform_device_count``; this
module sets it to the number of cores this process may use (CPU affinity and the cgroup CPU
quota, not ``os.cpu_count()``), once, before jax is imported.
"""
from __future__ import annotations

import math
import os
import sys
import threading
import time
import uuid
import warnings
from typing import NamedTuple

import numpy as np

from .. import cell as core
from .schema import SweepError

DEVICE_FLAG = "xla_force_host_platform_device_count"


class Part(NamedTuple):
    """Draws [start, stop) of one cell, run as one batch of ``batch`` (padded) draws."""

    cell: dict
    k: int  # chunk index within the cell
    start: int
    stop: int
    batch: int
    name: str  # file name under DIR/parts


def _cgroup_cpus() -> float | None:
    """CPUs allowed by a cgroup v2 (cpu.max) or v1 (cfs quota) limit; None without one."""
    for quota_file, period_file in (("/sys/fs/cgroup/cpu.max", None),
                                    ("/sys/fs/cgroup/cpu/cpu.cfs_quota_us", "/sys/fs/cgroup/cpu/cpu.cfs_period_us")):
        try:
            with open(quota_file) as fh:
                fields = fh.read().split()
            if period_file:
                with open(period_file) as fh:
                    fields.append(fh.read().strip())
            quota, period = fields[0], float(fields[1])
            if quota in ("max", "-1") or float(quota) <= 0 or period <= 0:
                return None
            return float(quota) / period
        except (OSError, ValueError, IndexError):
            continue
    return None


def usable_cpus() -> int:
    """Cores this process may run on: its CPU affinity, capped by a cgroup CPU quota."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        n = os.cpu_count() or 1
    quota = _cgroup_cpus()
    if quota is not None:
        n = min(n, max(1, math.ceil(quota)))
    return max(1, n)


def host_device_flags() -> bool:
    """One XLA host device per usable core, if jax is not imported yet and XLA_FLAGS does not
    already set a count; True when the count is (now) under omnijax's control or the user's."""
    flags = os.environ.get("XLA_FLAGS", "")
    if DEVICE_FLAG in flags:
        return True
    if "jax" in sys.modules:
        return False
    os.environ["XLA_FLAGS"] = f"{flags} --{DEVICE_FLAG}={usable_cpus()}".strip()
    return True


def check_local_devices(stacklevel: int = 3) -> int:
    """The number of local jax devices; warns when jax was started on the CPU with fewer
    devices than usable cores (jax imported before omnijax, so the flag came too late)."""
    import jax

    devs = jax.local_devices()
    cores = usable_cpus()
    if devs[0].platform == "cpu" and len(devs) < cores and DEVICE_FLAG not in os.environ.get("XLA_FLAGS", ""):
        warnings.warn(f"omnijax runs on {len(devs)} of this machine's {cores} CPU cores: jax was imported before "
                      f"omnijax, so the host device count could not be set. Import omnijax before jax, or start "
                      f"Python with XLA_FLAGS=--{DEVICE_FLAG}={cores}", RuntimeWarning, stacklevel=stacklevel)
    return len(devs)


_ONE_AT_A_TIME = threading.Lock()  # a part already uses every device: threads of a worker take turns


def run_part(cell: dict, start: int, stop: int, batch: int, devices=None):
    """Rows of draws [start, stop) of ``cell``. The draws are padded to ``batch`` (repeating
    the last), so every part of a sweep has one shape and one compilation. ``attrs["devices"]``
    holds the number of devices the part was sharded over (the replay needs it)."""
    host_device_flags()
    draws = np.arange(start, stop, dtype=np.int64)
    n = len(draws)
    padded = np.concatenate([draws, np.repeat(draws[-1:], max(batch - n, 0))])
    with _ONE_AT_A_TIME:
        df = core.run_rows(cell, padded, devices=devices, chunk=len(padded)).iloc[:n].reset_index(drop=True)
    df.attrs["devices"] = core.device_count(devices)
    return df


def program_key(part: Part) -> tuple:
    """What sets the programs a part flies: its cell's structure (``rollout.structure``), dtype,
    and its calls' batch and kappa shape (``cell.calls``). Parts with equal keys share compiled programs."""
    cell = part.cell
    size, vector = core.calls(cell, part.batch)
    return (core.structure(cell), cell.get("sim", {}).get("dtype"), vector, size)


class Timing:
    """What a local run spent, in seconds (``LocalExecutor.timing``, recorded in ``_sweep.json`` and
    ``--json``): ``programs`` built (compiled, or loaded from the persistent cache: ``engine.warm``),
    ``compile_s`` their build time summed over the threads that built them (they overlap),
    ``waiting_s`` the time parts waited for a program, ``flying_s`` the time parts flew."""

    def __init__(self):
        self.lock = threading.Lock()
        self.programs, self.compile_s, self.waiting_s, self.flying_s = 0, 0.0, 0.0, 0.0

    def add(self, **seconds) -> None:
        with self.lock:
            for name, value in seconds.items():
                setattr(self, name, getattr(self, name) + value)

    def record(self) -> dict:
        return dict(programs=self.programs, compile_s=round(self.compile_s, 3), waiting_s=round(self.waiting_s, 3),
                    flying_s=round(self.flying_s, 3))


class CompileAhead:
    """The programs of a list of parts, compiled on spare threads in the order the parts need them
    (``engine.warm``: compiled, or loaded from the persistent cache), while earlier parts fly:
    ``wait(part)`` returns once the part's programs are ready. A program that fails to build is left
    to its part, which raises the error itself."""

    def __init__(self, parts, devices=None, threads: int | None = None, timing: Timing | None = None):
        from concurrent.futures import ThreadPoolExecutor

        self.pool = ThreadPoolExecutor(max_workers=threads or usable_cpus(), thread_name_prefix="omnijax-compile")
        self.futures: dict = {}
        self.keys: dict = {}
        self.timing = Timing() if timing is None else timing
        for p in parts:
            try:
                key = program_key(p)
            except Exception:  # noqa: BLE001  (an invalid cell: its part reports it)
                continue
            self.keys[p.name] = key
            if key not in self.futures:
                self.futures[key] = self.pool.submit(_warm, p.cell, p.batch, devices, self.timing)

    def ready(self, part: Part) -> bool:
        """Whether the part's programs are built (or not being built here)."""
        fut = self.futures.get(self.keys.get(part.name))
        return fut is None or fut.done()

    def wait(self, part: Part) -> None:
        fut = self.futures.get(self.keys.get(part.name))
        if fut is not None:
            fut.result()

    def close(self) -> None:
        for fut in self.futures.values():
            fut.cancel()
        self.pool.shutdown(wait=True)


def _warm(cell: dict, batch: int, devices, timing: Timing) -> None:
    t0 = time.perf_counter()
    try:
        core.warm(cell, batch, devices)
    except Exception:  # noqa: BLE001  (the part raises it, with its context)
        return
    timing.add(programs=1, compile_s=time.perf_counter() - t0)


class LocalExecutor:
    """Parts one after the other, each sharded over this process's devices; the programs of the
    parts to come compile meanwhile on spare threads (``CompileAhead``)."""

    name = "local"

    def __init__(self, devices=None, ahead: bool = True):
        self.devices, self.ahead = devices, ahead
        self.timing = Timing()

    def map(self, parts, status=None):
        """Yields (part, rows) as the parts fly; ``status(text)`` (optional) hears "compiling" while
        a part waits for its program and None when it flies (the progress bar)."""
        parts = list(parts)
        host_device_flags()
        self.timing = Timing()
        ahead = CompileAhead(parts, self.devices, timing=self.timing) if self.ahead and parts else None
        try:
            for p in parts:
                if ahead is not None:
                    t0 = time.perf_counter()
                    if status is not None and not ahead.ready(p):
                        status("compiling")
                    ahead.wait(p)
                    self.timing.add(waiting_s=time.perf_counter() - t0)
                if status is not None:
                    status(None)
                t0 = time.perf_counter()
                rows = run_part(p.cell, p.start, p.stop, p.batch, self.devices)
                self.timing.add(flying_s=time.perf_counter() - t0)
                yield p, rows
        finally:
            if ahead is not None:
                ahead.close()

    def close(self):
        pass


def worker_versions() -> dict:
    """omnijax and jax versions of this process (run on each Dask worker)."""
    from importlib.metadata import version

    from .. import __version__

    return {"omnijax": __version__, "jax": version("jax")}


def compare_versions(seen: dict, mine: dict) -> list[str]:
    """Refuse workers of another omnijax version than ``mine``; notes on other jax versions."""
    other = {w: v["omnijax"] for w, v in seen.items() if v["omnijax"] != mine["omnijax"]}
    if other:
        raise SweepError(f"Dask workers run another omnijax version than this driver ({mine['omnijax']}): "
                         + ", ".join(f"{w}: {v}" for w, v in sorted(other.items())))
    jax_other = sorted({v["jax"] for v in seen.values()} - {mine["jax"]})
    return [f"Dask workers run jax {', '.join(jax_other)}, this driver {mine['jax']}: rows may differ in the last "
            "digits from a local run"] if jax_other else []


class DaskExecutor:
    """Parts as tasks on a Dask distributed cluster; each worker runs ``run_part`` on its own
    devices. ``address`` is a scheduler address (``tcp://host:8786``) or a ``Client``;
    ``scheduler_file`` the JSON file ``dask scheduler --scheduler-file`` writes. A failed task
    is retried ``retries`` times (on any worker). Every worker must run this omnijax version.

    Start workers with one thread each (``dask worker ADDRESS --nthreads 1``): a part uses
    every device of its worker, so a worker's threads run parts one at a time anyway."""

    name = "dask"

    def __init__(self, address=None, timeout: float = 30, scheduler_file=None, retries: int = 2, stream=None):
        try:
            from distributed import Client
        except ImportError:
            raise SweepError("running on a Dask cluster needs dask.distributed: pip install 'omnijax[dask]'") from None
        if (address is None) == (scheduler_file is None):
            raise SweepError("give the Dask scheduler as an address (--scheduler) or as a file (--scheduler-file), "
                             "one of the two")
        self.retries = int(retries)
        if isinstance(address, Client):
            self.client, self._own = address, False
        else:
            where = address if scheduler_file is None else f"the scheduler file {str(scheduler_file)!r}"
            try:
                self.client = (Client(address, timeout=timeout) if scheduler_file is None else
                               Client(scheduler_file=str(scheduler_file), timeout=timeout))
                self._own = True
            except (OSError, TimeoutError, ValueError) as err:
                raise SweepError(f"cannot reach the Dask scheduler at {where!r}: {err}") from None
        try:
            self.check_workers(stream)
        except BaseException:
            self.close()
            raise

    def check_workers(self, stream=None) -> dict:
        """{worker: versions}; refuses workers of another omnijax version, warns on other
        jax versions and on workers with several threads."""
        try:
            seen = self.client.run(worker_versions)
        except Exception as err:  # a worker that cannot import omnijax fails here
            raise SweepError(f"the Dask workers cannot run omnijax ({type(err).__name__}: {err}); install it on "
                             "every worker: pip install 'omnijax[dask]'") from None
        stream = sys.stderr if stream is None else stream
        for note in compare_versions(seen, worker_versions()):
            stream.write(f"warning: {note}\n")
        threads = {w: n for w, n in self.client.nthreads().items() if n > 1}
        if threads:
            stream.write(f"note: {len(threads)} Dask worker(s) have several threads; each runs one part at a time "
                         "(start workers with --nthreads 1)\n")
        return seen

    def map(self, parts, status=None):
        """Yields (part, rows) as the workers finish them (``status``: unused; the workers compile)."""
        from distributed import as_completed

        tag = uuid.uuid4().hex[:8]
        futures = {self.client.submit(run_part, p.cell, p.start, p.stop, p.batch, pure=False, retries=self.retries,
                                      key=f"omnijax-{p.name[:-8]}-{tag}"): p for p in parts}
        try:
            for fut in as_completed(futures):
                yield futures[fut], fut.result()
        finally:
            for fut in futures:
                fut.cancel()

    def close(self):
        if getattr(self, "_own", False):
            self.client.close()


def make_executor(scheduler=None, devices=None, scheduler_file=None, retries: int = 2):
    """A DaskExecutor for a scheduler address or file, else a LocalExecutor."""
    if scheduler or scheduler_file:
        return DaskExecutor(scheduler, scheduler_file=scheduler_file, retries=retries)
    return LocalExecutor(devices)
