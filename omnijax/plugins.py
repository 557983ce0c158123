"""Plug-ins: modules that register airframes, controllers, perturbation kinds and metrics when
imported (``docs/EXTENDING.md``).

An installed package declares its modules as entry points of the group ``omnijax.plugins``
(pyproject.toml: ``[project.entry-points."omnijax.plugins"]``, ``mine = "mypkg.airframe"``). They
are imported the first time the boundary (``omnijax.cell``) is asked for names or a cell, so the
command line, ``validate``, ``schema`` and every Dask worker see their entries. A sweep may also
name modules to import (``plugins: [mypkg.airframe]``, ``load``). Errors are ``ValueError``
naming the plug-in and what its import raised.
"""
from __future__ import annotations

import importlib
import re
import sys
from importlib.metadata import entry_points

GROUP = "omnijax.plugins"
MODULE_RE = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*$")
_read_for: tuple | None = None  # sys.path when the entry points were last imported
LOADED: dict = {}  # entry point name -> (module, distribution), in load order


def load_installed() -> dict:
    """Import every installed ``omnijax.plugins`` entry point (again only when ``sys.path``
    changed); returns ``LOADED``."""
    global _read_for
    key = tuple(sys.path)
    if key == _read_for:
        return LOADED
    for ep in entry_points(group=GROUP):
        dist = ep.dist.name if ep.dist is not None else "?"
        try:
            ep.load()
        except Exception as err:  # a plug-in's own failure: named, not a traceback
            raise ValueError(f"the installed plug-in {ep.name} = {ep.value} (distribution {dist!r}, entry point "
                             f"group {GROUP!r}) cannot be imported: {type(err).__name__}: {err}") from None
        LOADED[ep.name] = (ep.value, dist)
    _read_for = key
    return LOADED


def load(modules, where: str = "plugins") -> list[str]:
    """Import the modules a sweep names (``where``: the field's path, for messages); returns them."""
    if not isinstance(modules, list):
        raise ValueError(f"{where}: expected a list of module names (e.g. [mypkg.airframe]), got {modules!r}")
    for i, name in enumerate(modules):
        if not isinstance(name, str) or not MODULE_RE.match(name):
            raise ValueError(f"{where}[{i}]: expected a module name (e.g. mypkg.airframe), got {name!r}")
        try:
            importlib.import_module(name)
        except Exception as err:  # ModuleNotFoundError, or whatever the module's own code raised
            raise ValueError(f"{where}[{i}]: cannot import the plug-in module {name!r}: "
                             f"{type(err).__name__}: {err}") from None
    return list(modules)
