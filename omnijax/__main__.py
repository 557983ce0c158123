"""``python -m omnijax COMMAND ...``: the same as ``omnijax COMMAND ...`` (``omnijax.cli``)."""
from .cli import main

if __name__ == "__main__":
    raise SystemExit(main())
