"""``python -m omnijax COMMAND ...``: the same as ``omnijax COMMAND ...`` (``omnijax.cli``)."""
from .cli import entry

if __name__ == "__main__":
    entry()
