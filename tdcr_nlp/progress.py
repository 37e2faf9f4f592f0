"""Progress of long work on stderr (layer 5): a tqdm bar with rate and ETA when stderr is a terminal, plain
periodic lines when it is not (a log file, a CI job, a pipe)."""

from __future__ import annotations

import sys
import time
from typing import TextIO

PLAIN_EVERY_S = 10.0  # a plain line at most this often (and at the first and last piece)


def _duration(seconds: float) -> str:
    seconds = max(0.0, seconds)
    if seconds < 60:
        return f"{seconds:.0f} s"
    if seconds < 3600:
        return f"{seconds // 60:.0f} min {seconds % 60:02.0f} s"
    return f"{seconds // 3600:.0f} h {seconds % 3600 // 60:02.0f} min"


class Progress:
    """``update(message)`` once per finished piece; ``close()`` at the end.

    Parameters
    ----------
    total : pieces in all
    initial : pieces already finished (a resumed run)
    unit : what a piece is ("scene", "run", "layout")
    label : the work's name, first on every plain line
    stream : where to write (default: stderr); a bar only when it is a terminal
    enabled : False writes nothing
    """

    def __init__(self, total: int, *, initial: int = 0, unit: str = "piece", label: str = "",
                 stream: TextIO | None = None, enabled: bool = True):
        self.total, self.done, self.unit, self.label = total, initial, unit, label
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self._start_done = initial
        self._start = time.monotonic()
        self._last_line = -PLAIN_EVERY_S
        self._bar = None
        if enabled and getattr(self.stream, "isatty", lambda: False)():
            from tqdm import tqdm

            self._bar = tqdm(total=total, initial=initial, unit=unit, desc=label or None, file=self.stream,
                             dynamic_ncols=True, leave=True)

    def update(self, message: str = "") -> None:
        """One more piece finished; ``message`` says how it went."""
        self.done += 1
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.update(1)
            if message:
                self._bar.set_postfix_str(message, refresh=False)
            return
        now = time.monotonic()
        if now - self._last_line < PLAIN_EVERY_S and self.done not in (self._start_done + 1, self.total):
            return
        self._last_line = now
        elapsed = now - self._start
        rate = (self.done - self._start_done) / elapsed if elapsed > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else float("nan")
        eta_text = _duration(eta) if eta == eta else "?"
        head = f"{self.label}: " if self.label else ""
        tail = f": {message}" if message else ""
        print(f"{head}[{self.done}/{self.total}] {self.done / max(self.total, 1):.0%}, {rate:.2f} {self.unit}s/s, "
              f"ETA {eta_text}{tail}", file=self.stream, flush=True)

    def close(self) -> None:
        """End the bar (plain lines need nothing)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
