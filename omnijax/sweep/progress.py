"""A text progress bar with an ETA over the parts of a sweep (stderr, no dependency).

On a terminal it redraws one line; otherwise (a log, a pipe) it prints a line at most every
``every`` seconds and at the end. The ETA is elapsed / done * remaining over parts run in
this session (the first part includes compilation, so early estimates run high)."""
from __future__ import annotations

import sys
import time


def _clock(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


class Progress:
    def __init__(self, total: int, done: int = 0, label: str = "parts", stream=None, width: int = 30,
                 every: float = 2.0, enabled: bool = True):
        self.total, self.start_done, self.done = total, done, done
        self.label, self.width, self.every, self.enabled = label, width, every, enabled
        self.stream = sys.stderr if stream is None else stream
        self.tty = getattr(self.stream, "isatty", lambda: False)()
        self.t0 = time.monotonic()
        self._last = -1e9

    def line(self) -> str:
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(frac * self.width)
        elapsed = time.monotonic() - self.t0
        ran = self.done - self.start_done
        eta = _clock(elapsed / ran * (self.total - self.done)) if ran else "?"
        return (f"[{bar:<{self.width}}] {self.done}/{self.total} {self.label} {100 * frac:5.1f}%  "
                f"elapsed {_clock(elapsed)}  ETA {eta}")

    def update(self, n: int = 1) -> None:
        self.done += n
        if not self.enabled:
            return
        now = time.monotonic()
        final = self.done >= self.total
        if self.tty:
            self.stream.write("\r" + self.line() + ("\n" if final else ""))
        elif final or now - self._last >= self.every:
            self.stream.write(self.line() + "\n")
            self._last = now
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty and self.done < self.total:
            self.stream.write("\n")
            self.stream.flush()
