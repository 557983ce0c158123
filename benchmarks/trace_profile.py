"""Where the time of a chunk goes: the wall time of each operation XLA:CPU runs, from the
profiler's trace, attributed to the omnijax functions that traced it.

    python3 benchmarks/trace_profile.py [--uncertainties all] [--batch 4096] [--duration 0.3]
                                        [--by function|stage|fusion|compile] [--top 30]

The program is ``core.py``'s timed one (``runner._chunk_fn`` on every local device), compiled,
run once to warm up, then once under ``jax.profiler.trace``. XLA:CPU's thunk executor records
every operation it runs (a fusion, a conditional, a loop) as a trace event per device thread;
an event's self time is its duration less that of the events nested in it. Each fusion's self
time is attributed through its root instruction's stack frame (``hlo_profile.Module``), as
``hlo_profile.py`` attributes operations: ``--by function`` (innermost omnijax function),
``--by stage`` (innermost frame in ``rollout.py``), or ``--by fusion`` (each fusion, with its
calls, time per call, output shape and the number of its operands that are whole (batch, ...)
arrays). Events that are not fusions (copies, the executor's own work) are listed by their kind
in brackets.

What it showed (docs/performance.md, "Time per fusion"): a fusion's time follows the arrays it
streams more than its operations: a 12-operation fusion reading nine (B, nu) arrays took almost
three times as long as a 117-operation one reading a few.

``--by compile`` profiles the compilation of the same program instead (``compile_phases``): the
trace events XLA records for its passes and code generation, by total time (an event with those
nested in it) and by self time. On 2026-12-22 it showed where the ~14 s go: LLVM's code
generation about half, the fusion emitters a third, SPMD partitioning about 2 s.
"""
from __future__ import annotations

import os

os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={os.cpu_count() or 1}")

import argparse  # noqa: E402
import collections  # noqa: E402
import glob  # noqa: E402
import gzip  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import core  # noqa: E402
import hlo_profile  # noqa: E402

_FUSION = re.compile(r"\s*(?:ROOT )?%?(\S+) = (\S+) fusion\((.*?)\), kind=\w+, calls=%?([\w.\-]+)")


def self_times(events: list) -> tuple[collections.Counter, collections.Counter]:
    """({name: self time, us}, {name: calls}) of complete ('X') trace events, per thread: each
    event's duration less that of the events nested in it."""
    t, n = collections.Counter(), collections.Counter()
    threads = collections.defaultdict(list)
    for e in events:
        if e.get("ph") == "X":
            threads[(e.get("pid"), e.get("tid"))].append(e)
    for evs in threads.values():
        evs.sort(key=lambda e: (e["ts"], -e.get("dur", 0)))
        stack = []
        for e in evs:
            start, end = e["ts"], e["ts"] + e.get("dur", 0)
            while stack and stack[-1][0] <= start:
                stack.pop()
            if stack and stack[-1][0] >= end:
                t[stack[-1][1]] -= e.get("dur", 0)
            t[e["name"]] += e.get("dur", 0)
            n[e["name"]] += 1
            stack.append((end, e["name"]))
    return t, n


def fusions(text: str) -> dict:
    """{fusion instruction name: (output shape, operand count, root instruction line)} of an HLO module."""
    mod, out = hlo_profile.Module(text), {}
    for lines in mod.comps.values():
        for line in lines:
            m = _FUSION.match(line)
            if m:
                root = next(ln for ln in mod.comps[m.group(4)] if ln.strip().startswith("ROOT"))
                out[m.group(1)] = (m.group(2), len([a for a in m.group(3).split(",") if a.strip()]), root)
    return out


def attribute(events: list, text: str, by: str = "function") -> dict:
    """{'time': Counter(where -> us), 'calls': Counter, 'total': us in the executor's operations}."""
    t, n = self_times(events)
    mod, fus = hlo_profile.Module(text), fusions(text)
    time, calls = collections.Counter(), collections.Counter()
    for name, us in t.items():
        if name in fus:
            shape, n_args, root = fus[name]
            where = (f"{name} {shape} ({n_args} operands) {hlo_profile._where(mod.chain(root), 'function')}"
                     if by == "fusion" else hlo_profile._where(mod.chain(root), by))
        elif name.startswith(("$", "ThunkExecutor", "Pjit", "end:", "Wait")):
            continue  # Python frames, the executor's waits, dispatch: not an operation
        else:
            where = f"[{name.split('.')[0]}]"
        time[where] += us
        calls[where] += n[name]
    return dict(time=time, calls=calls, total=sum(time.values()))


def _lowered(unc: str, batch: int, duration: float):
    """(core.py's chunk program lowered for ``batch`` draws, its arguments)."""
    from omnijax import runner
    sim, cell = core.make(batch, unc, duration)
    fn = runner._chunk_fn(sim, runner.local_devices(1 if batch < len(jax.local_devices()) else None))
    args = core.chunk_args(cell, batch)
    return fn.lower(*args), args


def _profiled(fn) -> tuple:
    """(fn(), its trace events, wall s) of one call of fn under ``jax.profiler.trace``."""
    import time

    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d, create_perfetto_trace=True):
            t0 = time.perf_counter()
            out = fn()
            wall = time.perf_counter() - t0
        (path,) = glob.glob(f"{d}/**/perfetto_trace.json.gz", recursive=True)
        with gzip.open(path) as f:
            data = json.load(f)
    return out, data["traceEvents"] if isinstance(data, dict) else data, wall


def trace(unc: str, batch: int, duration: float) -> tuple[list, str, float]:
    """(trace events, optimized HLO text, wall s) of one profiled call of core.py's chunk program."""
    lowered, args = _lowered(unc, batch, duration)
    compiled = lowered.compile()
    jax.block_until_ready(compiled(*args))
    _, events, wall = _profiled(lambda: jax.block_until_ready(compiled(*args)))
    return events, compiled.as_text(), wall


def compile_phases(unc: str, batch: int) -> tuple[collections.Counter, collections.Counter, collections.Counter, float]:
    """(total us, self us, calls) per trace event name of one compilation of core.py's chunk
    program (XLA's passes and code generation), and the compilation's wall s. The compilation
    cache is cleared first, so it is a real one."""
    lowered, _ = _lowered(unc, batch, 0.02)
    jax.clear_caches()
    enabled = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)  # a real compilation, not a load from disk
    try:
        _, events, wall = _profiled(lowered.compile)
    finally:
        jax.config.update("jax_enable_compilation_cache", enabled)
    own, calls = self_times(events)
    total = collections.Counter()
    for e in events:
        if e.get("ph") == "X":
            total[e["name"]] += e.get("dur", 0)
    return total, own, calls, wall


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uncertainties", default="all", choices=("none", "all"))
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--duration", type=float, default=0.3, help="simulated seconds of the profiled call")
    ap.add_argument("--by", default="function", choices=("function", "stage", "fusion", "compile"))
    ap.add_argument("--top", type=int, default=30)
    a = ap.parse_args(argv)
    if a.by == "compile":
        total, own, calls, wall = compile_phases(a.uncertainties, a.batch)
        print(f"# compile {a.uncertainties}, batch {a.batch}: {wall:.2f} s (profiled)")
        for title, c in (("by total time (with nested events)", total), ("by self time", own)):
            print(f"## {title}")
            for k, us in c.most_common(a.top):
                print(f"{us / 1e6:8.2f} s {calls[k]:7d} calls  {k[:100]}")
        return
    events, text, wall = trace(a.uncertainties, a.batch, a.duration)
    p = attribute(events, text, a.by)
    print(f"# {a.uncertainties}, batch {a.batch}, {a.duration} s: wall {wall:.3f} s (profiled), "
          f"{p['total'] / 1e3:.1f} ms in operations over {len(jax.local_devices())} device thread(s)")
    for k, us in p["time"].most_common(a.top):
        print(f"{us / 1e3:9.1f} ms {us / p['total']:6.1%} {p['calls'][k]:7d} calls "
              f"{us / max(p['calls'][k], 1):8.1f} us/call  {k}")


if __name__ == "__main__":
    main()
