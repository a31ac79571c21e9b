"""A tqdm progress bar for long replay work, shown only when stderr is a terminal."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from tqdm import tqdm


@contextmanager
def bar(total: int, desc: str, unit: str = "tick", scale: bool = False) -> Iterator[Callable[[int], None]]:
    """Yield ``advance(n)``; the bar is drawn on stderr when it is a TTY and off otherwise."""
    shown = sys.stderr.isatty()
    if not shown:
        yield lambda _n: None
        return
    tqdm.monitor_interval = 0  # no monitor thread (check may fork workers)
    with tqdm(total=total, desc=desc, unit=unit, unit_scale=scale, file=sys.stderr, leave=False,
              mininterval=0.2, dynamic_ncols=True) as t:
        yield t.update


class LineProgress:
    """A one-line status on stderr, redrawn in place at most five times a second (a TTY only).

    ``update(t_ns)`` takes the log time [ns] of the message just handled; the line shows it
    against the span [``start_ns``, ``end_ns``] and the number of messages so far.
    """

    def __init__(self, desc: str, start_ns: int, end_ns: int, every_s: float = 0.2) -> None:
        self.desc, self.start_ns, self.end_ns, self.every_s = desc, start_ns, end_ns, every_s
        self.shown = sys.stderr.isatty()
        self.count, self._last, self._t_ns = 0, 0.0, start_ns

    def line(self, t_ns: int) -> str:
        """The status text for log time ``t_ns``."""
        span = max(self.end_ns - self.start_ns, 1)
        pct = 100.0 * min(max(t_ns - self.start_ns, 0), span) / span
        return (f"{self.desc}: t = {t_ns / 1e9:.1f} s of {self.start_ns / 1e9:.1f} .. {self.end_ns / 1e9:.1f} s sim "
                f"({pct:3.0f}%), {self.count} messages")

    def update(self, t_ns: int) -> None:
        """Count one message at log time ``t_ns``; redraw if it is time to."""
        import time

        self.count += 1
        self._t_ns = t_ns
        if not self.shown:
            return
        now = time.monotonic()
        if now - self._last >= self.every_s:
            self._last = now
            sys.stderr.write("\r\x1b[K" + self.line(t_ns))
            sys.stderr.flush()

    def close(self) -> None:
        """Draw the last status and end its line, so the final report starts on a line of its own."""
        if self.shown and self.count:
            sys.stderr.write("\r\x1b[K" + self.line(self._t_ns) + "\n")
            sys.stderr.flush()
