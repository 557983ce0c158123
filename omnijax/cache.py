"""JAX's persistent compilation cache, on by default: a program compiled once is loaded from disk by
every later process that flies the same structure (``rollout.structure``), instead of compiled again.

Where: ``$OMNIJAX_CACHE_DIR``, else ``$XDG_CACHE_HOME/omnijax``, else ``~/.cache/omnijax`` (the XDG
convention), created readable by its user only (mode 0700). How big: one entry per compiled program
(a rollout: a few hundred KB to a few MB), at most ``MAX_BYTES`` in all, the least recently
used removed first (``jax_compilation_cache_max_size``). Off: ``OMNIJAX_CACHE=0`` in the environment,
or ``omnijax.cache.disable()`` before the first flight. A cache folder the user has already given
jax (``jax_compilation_cache_dir``) is left as it is. Clearing it: delete the folder. An entry that a
killed process left half written is repaired when the cache is turned on (``repair``).
"""
from __future__ import annotations

import os
from pathlib import Path

ENV_OFF = "OMNIJAX_CACHE"  # "0", "off", "false" or "no": no persistent cache
ENV_DIR = "OMNIJAX_CACHE_DIR"
MAX_BYTES = 2 << 30  # 2 GiB
MIN_COMPILE_S = 1.0  # programs that compile faster are not worth a file

_state = {"decided": False, "folder": None}


def folder() -> Path:
    """The cache folder this process would use (not created)."""
    if os.environ.get(ENV_DIR):
        return Path(os.environ[ENV_DIR]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base).expanduser() / "omnijax"


def wanted() -> bool:
    """Whether the environment leaves the persistent cache on."""
    return os.environ.get(ENV_OFF, "1").strip().lower() not in ("0", "off", "false", "no")


def disable() -> None:
    """No persistent cache in this process from now on (jax's setting is cleared if omnijax set it)."""
    import jax

    if _state["folder"] is not None:
        jax.config.update("jax_compilation_cache_dir", None)
    _state.update(decided=True, folder=None)


def ensure() -> Path | None:
    """Turn the cache on once per process, unless it is off or the user configured jax's own; returns
    the folder in use (None: none). Called before a rollout is compiled (``runner``)."""
    if _state["decided"]:
        return _state["folder"]
    _state["decided"] = True
    import jax

    if not wanted() or jax.config.jax_compilation_cache_dir:
        return None
    path = folder()
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        if path.stat().st_uid == os.getuid():
            path.chmod(0o700)
    except OSError:
        return None  # an unwritable cache folder costs compile time, never a run
    repair(path)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_S)
    jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)
    try:  # jax decides at its first compilation whether a cache is in use: decide again
        from jax._src import compilation_cache

        compilation_cache.reset_cache()
    except (ImportError, AttributeError):
        pass
    _state["folder"] = path
    return path


def repair(path: Path) -> int:
    """Give each entry of the cache folder that has no ``-atime`` file the oldest access time (0), under
    jax's lock of the folder; returns how many. jax 0.10's size-capped cache reads every entry's
    ``-atime`` before it writes one, so one entry left without it (a process killed between jax's two
    writes of an entry) made every later write fail, silently but for a warning: the cache kept
    serving what it held and stored nothing new (jax issue 39880, fixed upstream by PR 39883, as here:
    a missing time reads as the oldest)."""
    try:
        import filelock
    except ImportError:  # jax then keeps no size cap and reads no -atime files
        return 0
    fixed = 0
    try:
        with filelock.FileLock(path / ".lockfile", timeout=10):  # jax's LRUCache lock (jax/_src/lru_cache.py)
            for entry in path.glob("*-cache"):
                atime = entry.with_name(entry.name.removesuffix("-cache") + "-atime")
                if not atime.exists():
                    atime.write_bytes(bytes(8))
                    fixed += 1
    except OSError:  # the lock not had in 10 s (filelock.Timeout), or an unwritable folder: left as it is
        pass
    return fixed
