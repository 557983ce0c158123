"""One module per airframe; each calls ``configs.register`` at import. Every module of this
package is imported here (the paper's four first), so a new airframe is one new file."""
import importlib
import pkgutil

for _mod in ["paper"] + sorted(m.name for m in pkgutil.iter_modules(__path__) if m.name != "paper"):
    importlib.import_module(f"{__name__}.{_mod}")
