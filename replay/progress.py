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
