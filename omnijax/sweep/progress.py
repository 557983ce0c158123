"""The progress bar over the parts of a sweep: tqdm (stderr), or its notebook widget in Jupyter.

On a terminal it redraws one line; in a log or a pipe it writes a line at most every
``every`` seconds and at the end. The rate and ETA count only the parts run in this session
(the first part includes compilation, so early estimates run high)."""
from __future__ import annotations

import sys


def _in_notebook() -> bool:
    shell = sys.modules.get("IPython")
    try:
        return shell is not None and type(shell.get_ipython()).__name__ == "ZMQInteractiveShell"
    except Exception:
        return False


class Progress:
    """``update()`` once per finished part; ``close()`` at the end (also after an error)."""

    def __init__(self, total: int, done: int = 0, label: str = "parts", stream=None, every: float = 2.0,
                 enabled: bool = True):
        self.total, self.done, self.enabled = total, done, enabled
        self.bar = None
        if not enabled:
            return
        stream = sys.stderr if stream is None else stream
        tty = getattr(stream, "isatty", lambda: False)()
        if _in_notebook() and stream is sys.stderr:
            from tqdm.auto import tqdm
        else:
            from tqdm import tqdm
        self.bar = tqdm(total=total, initial=done, unit="part", desc=label, file=stream, dynamic_ncols=tty,
                        ncols=None if tty else 100, mininterval=0.1 if tty else every,
                        maxinterval=every if tty else 60 * every, smoothing=0.1, leave=True)

    def update(self, n: int = 1) -> None:
        self.done += n
        if self.bar is not None:
            self.bar.update(n)

    def status(self, text: str | None) -> None:
        """What the run is doing beside the count ("compiling"), or nothing (None)."""
        if self.bar is not None:
            self.bar.set_postfix_str(text or "", refresh=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
