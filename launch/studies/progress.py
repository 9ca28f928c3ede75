"""A study's progress on stderr: runs done, the time so far and an estimate of the time left.

On a terminal one line, rewritten in place at most every REDRAW_S; elsewhere (a log, a pipe) a
line at each tenth of the study, so that a log shows the pace without a line per run.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

REDRAW_S = 0.25


class Progress:
    def __init__(self, total: int, what: str, stream: TextIO | None = None) -> None:
        self.total, self.what = total, what
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty()
        self.start = time.monotonic()
        self.done = 0
        self._drawn = 0.0
        self._tenth = 0

    def advance(self, n: int) -> None:
        self.done += n
        now = time.monotonic()
        if self.tty:
            if now - self._drawn >= REDRAW_S or self.done >= self.total:
                self._drawn = now
                print(f"\r  {self.line(now)}", end="", file=self.stream, flush=True)
        elif self.done * 10 // max(1, self.total) > self._tenth:
            self._tenth = self.done * 10 // max(1, self.total)
            print(f"  {self.line(now)}", file=self.stream, flush=True)

    def line(self, now: float) -> str:
        """'250/1000 draws, 2.1 s, about 6.3 s left'"""
        elapsed = now - self.start
        text = f"{self.done}/{self.total} {self.what}, {elapsed:.1f} s"
        if 0 < self.done < self.total:
            text += f", about {elapsed / self.done * (self.total - self.done):.1f} s left"
        return text

    def close(self) -> None:
        if self.tty:
            print(file=self.stream, flush=True)
