"""Compiled rollouts kept on disk as executables, so that a later process skips tracing and lowering
them: with jax's persistent cache alone (``omnijax.cache``) a warm run still traces and lowers every
program (about 1.2 s each on a 2-core CPU, holding Python's lock) before jax finds its compiled code.

``Program(fn, static, devices, own_code)`` wraps a jitted rollout. Its first call for a signature
of arguments (the pytree, shapes, dtypes and weak types of its leaves) reads a reference file
(``*.omnijax-ref``) under a source key: a SHA-256 of the static description (the Sim's structure
and the devices), the signature, the source of every omnijax module, the versions of jax, jaxlib
and numpy, the jax settings that change a trace, ``XLA_FLAGS`` and the host's processor (a cache
folder may be shared by machines). The reference names the executable's file, which is keyed by
the program itself (``program_key``: the lowered text, the signature, the devices, the compile
options and the rest but the source). Without a reference the program is traced and lowered; an
executable stored under its program key (an earlier version of omnijax that lowered the same
program) is loaded, else XLA compiles it and it is stored there; a reference is then written, so
that after an edit of omnijax that leaves a program as it was the next process neither traces nor
compiles it.

On XLA:CPU a program that jax loaded from its own persistent cache serializes without part of its
code (jax 0.10: running the copy fails with "Function ... not found"), so a rollout is compiled
under a key of jax's cache that plain jit calls leave empty (``compiled.APART``: one of XLA's options, at its
default value, where this XLA knows it) and jax keeps no copy of it (``_no_jax_copy``): XLA compiles
it, and it is stored.
A stored executable that does not load or fails its first call is deleted and the program
compiled. A process that compiles a program holds a lock on its reference (``*.omnijax-ref.lock``,
``filelock``): another that needs the same program meanwhile (a pytest-xdist or Dask worker, a
second command) waits for it and loads what it stored, rather than compiling it too on the same
cores (after ``LOCK_WAIT`` it compiles it itself). Files sit beside jax's in the cache folder,
named ``*.omnijax-exe`` and ``*.omnijax-ref``, written atomically, readable by their user only; the
``KEEP`` most recently used executables (and four times as many references) are kept. Off wherever
the cache folder is (``OMNIJAX_CACHE=0``, ``cache.disable()``, a folder the user gave jax), and for
rollouts that run code from outside omnijax (a registered metric, perturbation kind or controller):
the source digest does not cover it. Code that replaces omnijax's functions while it runs must turn
the cache off.
"""
from __future__ import annotations

import functools
import hashlib
import math
import os
import pickle
import re
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path

from . import cache
from .compiled import APART

SUFFIX = ".omnijax-exe"
REF = ".omnijax-ref"  # a small file under the source's key that names the executable (``Program``)
NAME = re.compile(r"[0-9a-f]{64}" + re.escape(SUFFIX))  # what a reference may name
KEEP = 64  # executables kept in the folder (a rollout's: 1-10 MB)
LOCK = ".lock"  # beside an executable's file: held by the process compiling it (``Program``)
LOCK_WAIT = 600.0  # s a process waits for another to compile a program before it compiles it too
FORMAT = 3  # the files' layout; part of the keys
SETTINGS = ("jax_enable_x64", "jax_numpy_rank_promotion", "jax_numpy_dtype_promotion", "jax_default_matmul_precision",
            "jax_threefry_partitionable", "jax_default_prng_impl", "jax_random_seed_offset", "jax_enable_checks",
            "jax_debug_nans", "jax_disable_jit")  # where jax does not list its trace settings (``settings``)
_PACKAGE = Path(__file__).resolve().parent
_XLA_FLAGS = os.environ.get("XLA_FLAGS", "")  # as the backend will start with them (read at import)
_HIT = "/jax/compilation_cache/cache_hits"  # jax's event: a program came from its persistent cache
_COMPILED = "/jax/core/compile/backend_compile_duration"  # jax's event: XLA compiled a program
_here = threading.local()  # .hit, .compiled: those events in this thread since the last reset (``_compile``)


def _on_event(event: str, **_) -> None:
    if event == _HIT:
        _here.hit = True


def _on_duration(event: str, duration: float, **_) -> None:
    if event == _COMPILED:
        _here.compiled = True


@functools.cache
def _listen() -> None:
    import jax

    jax.monitoring.register_event_listener(_on_event)
    jax.monitoring.register_event_duration_secs_listener(_on_duration)


def _digest() -> str | None:
    """SHA-256 of every omnijax module's path and bytes; None where there are no sources to read."""
    h, n = hashlib.sha256(), 0
    for path in sorted(_PACKAGE.rglob("*.py")):
        h.update(str(path.relative_to(_PACKAGE)).encode() + b"\0" + path.read_bytes() + b"\0")
        n += 1
    return h.hexdigest() if n else None


_SOURCE = _digest()  # read at import, as the code this process runs was: a later edit does not change it


def source_digest() -> str | None:
    """The digest of omnijax's source as this process imported it (None: the store is off)."""
    return _SOURCE


def settings() -> tuple:
    """The jax settings a trace depends on, with their values here (in this thread's contexts)."""
    import jax

    try:
        from jax._src.config import trace_context_names

        names = tuple(n for n in trace_context_names() if n.startswith("jax_"))
    except (ImportError, AttributeError):
        names = SETTINGS
    return tuple((n, str(getattr(jax.config, n, None))) for n in names)


def signature(args) -> str:
    """The arguments as a trace sees them: their pytree and each leaf's shape, dtype and weak type."""
    import jax

    leaves, tree = jax.tree.flatten(args)
    return f"{tree}|" + ",".join(str(jax.typeof(x)) for x in leaves)


@functools.cache
def host() -> str:
    """The processor the code is compiled for (XLA:CPU targets the host's instruction set): its
    architecture and, on Linux, the model and feature flags of /proc/cpuinfo."""
    import platform

    text = ""
    try:
        with open("/proc/cpuinfo") as fh:
            text = "".join(sorted({ln for ln in fh if ln.startswith(("model name", "flags", "Features"))}))
    except OSError:
        pass
    return platform.machine() + "|" + platform.processor() + "|" + text


def key(static: str, sig: str) -> str:
    """The file name stem of an executable: SHA-256 of everything its compiled code depends on."""
    import jax
    import jaxlib
    import numpy as np

    parts = (FORMAT, jax.__version__, jaxlib.__version__, np.__version__, _XLA_FLAGS, settings(), host(),
             source_digest(), static, sig)
    return hashlib.sha256(repr(parts).encode()).hexdigest()


def program_key(text: str, devices: tuple, sig: str) -> str:
    """The file name stem of an executable: SHA-256 of the lowered program's text (without source
    locations; its results' pytree paths are in it), the arguments' signature, the devices, the
    rollouts' compile options and what else ``key`` names but the source: one file for every version of
    omnijax that lowers the same program."""
    import jax
    import jaxlib
    import numpy as np

    from . import compiled

    platform = devices[0].platform
    parts = (FORMAT, jax.__version__, jaxlib.__version__, np.__version__, _XLA_FLAGS, host(),
             [(d.platform, d.id, d.device_kind) for d in devices], compiled.options(platform),
             hashlib.sha256(text.encode()).hexdigest(), sig)
    return hashlib.sha256(repr(parts).encode()).hexdigest()


class Program:
    """A jitted function whose executables are kept on disk (module docstring). ``own_code()`` says
    whether the traced code is omnijax's alone (else: jit as usual). Attributes other than calling
    (``lower``, ``trace``, ...) are the jitted function's."""

    def __init__(self, fn: Callable, static: str, devices: tuple, own_code: Callable[[], bool]):
        self.fn, self.static, self.devices, self.own_code = fn, static, devices, own_code
        self._loaded: dict = {}
        self._lock = threading.Lock()

    def __getattr__(self, name):
        fn = self.__dict__.get("fn")
        if fn is None or name.startswith("__"):
            raise AttributeError(name)
        return getattr(fn, name)

    def __call__(self, *args):
        folder = cache.ensure()
        if folder is None or source_digest() is None or not self.own_code():
            return self.fn(*args)
        ref = folder / (key(self.static, signature(args)) + REF)
        with self._lock:  # keyed on everything the trace depends on (x64 and the other settings too)
            exe = self._loaded.get(ref.name)
            if exe is None:
                done = self._first_call(ref, args)
                if done is not None:
                    return done[0]
                import filelock

                try:  # another process compiling this program: wait for it and load what it stored
                    with filelock.FileLock(str(ref) + LOCK, timeout=LOCK_WAIT):
                        return (self._first_call(ref, args) or self._compile(ref, args))[0]
                except filelock.Timeout:  # it takes too long (or hangs): compile it here too
                    return self._compile(ref, args)[0]
        return exe(*args)

    def _first_call(self, ref: Path, args):
        """(the output,) of the executable that ``ref`` names, called on ``args``; None where there is
        none (``_run_stored``)."""
        try:
            name = ref.read_text().strip()
        except (OSError, UnicodeDecodeError):
            return None
        if not NAME.fullmatch(name):  # not a file this module wrote
            ref.unlink(missing_ok=True)
            return None
        done = self._run_stored(ref.parent / name, args, ref.name)
        if done is None:
            ref.unlink(missing_ok=True)
        else:
            _touch(ref)
        return done

    def _run_stored(self, path: Path, args, name: str):
        """(the output,) of the executable stored at ``path`` called on ``args``, which keeps it
        loaded (as ``name``); None where none loads or it fails that first call (its file is then deleted)."""
        import jax

        exe = self._load(path)
        if exe is None:
            return None
        try:
            out = jax.block_until_ready(exe(*args))
        except Exception:  # noqa: BLE001  (an executable that cannot run here: compile it again)
            path.unlink(missing_ok=True)
            return None
        self._loaded[name] = exe
        return (out,)

    def _load(self, path: Path):
        """The executable stored at ``path``, or None (none there, or a file that does not load)."""
        from jax.experimental.serialize_executable import deserialize_and_load

        if not path.is_file():
            return None
        try:
            with open(path, "rb") as fh:
                payload, in_tree, out_tree = pickle.load(fh)
            exe = deserialize_and_load(payload, in_tree, out_tree, backend=self.devices[0].platform,
                                       execution_devices=list(self.devices))
        except Exception:  # noqa: BLE001  (a truncated or foreign file: removed, the program compiled instead)
            path.unlink(missing_ok=True)
            return None
        _touch(path)
        return exe

    def _compile(self, ref: Path, args):
        """Trace and lower for ``args``; (the output,) of the first call of the executable stored under
        the lowered program's key (``program_key``: another version of omnijax compiled the same
        program), else of the one XLA compiles now, stored there. ``ref`` then names that file."""
        from jax.experimental.serialize_executable import serialize

        from . import compiled

        lowered = self.fn.lower(*args)
        path = ref.parent / (program_key(lowered.as_text(), self.devices, signature(args)) + SUFFIX)
        done = self._run_stored(path, args, ref.name)
        if done is None:
            _listen()
            _here.hit = _here.compiled = False
            if self.devices[0].platform == "cpu" and compiled.known(APART):
                with _no_jax_copy():
                    exe = lowered.compile(compiler_options=APART)
            else:
                exe = lowered.compile()
            if _here.compiled and not _here.hit:  # XLA compiled it now (one jax loaded would not serialize whole)
                try:
                    _store(path, pickle.dumps(serialize(exe)))
                except Exception:  # noqa: BLE001  (a full disk or an executable jax cannot serialize costs time, not a run)
                    pass
            self._loaded[ref.name] = exe
            done = (exe(*args),)
        if path.is_file():
            try:
                _store(ref, path.name.encode())
            except OSError:
                pass
        return done


def _touch(path: Path) -> None:
    """Mark ``path`` recently used (a file another process's eviction removed meanwhile is no error)."""
    try:
        os.utime(path)
    except OSError:
        pass


def _no_jax_copy():
    """A context in which jax writes no program it compiles in this thread to its own persistent cache
    (its ``jax_persistent_cache_min_compile_time_secs`` at infinity): a rollout's one copy is the
    executable stored here. A no-op where this jax has no such thread-local setting."""
    import contextlib

    try:
        from jax._src import config

        return config.persistent_cache_min_compile_time_secs(math.inf)
    except (ImportError, AttributeError, TypeError):
        return contextlib.nullcontext()


def _mtime(path: Path) -> float:
    try:
        return path.stat().st_mtime
    except OSError:  # removed meanwhile
        return 0.0


def _store(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (mode 0600), then keep the ``KEEP`` most recently used files."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".part")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    suffix = REF if path.name.endswith(REF) else SUFFIX
    files = sorted(path.parent.glob("*" + suffix), key=_mtime, reverse=True)
    for old in files[KEEP * (4 if suffix == REF else 1):]:
        old.unlink(missing_ok=True)
        Path(str(old) + LOCK).unlink(missing_ok=True)
