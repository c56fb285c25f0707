"""Progress of long work: tqdm's bar on a terminal, log lines (done, rate, ETA) when the output is a file or a pipe.

A bar redrawn with carriage returns reads as one endless line in a log file; :class:`Progress` writes instead one
line per step, or per ``every_s`` seconds when steps are many and short (sb3's ``verbose=1`` convention).
"""

from __future__ import annotations

import sys
import time
from typing import Any, TextIO

__all__ = ["Progress"]


class Progress:
    """``total`` steps of work called ``desc``, counted in ``unit``.

    Args:
        total: steps in all.
        desc: what is being done (the bar's label, each log line's start).
        unit: what a step is (``"it"``, ``"split"``, ``"member"``).
        initial: steps already done (a resumed training).
        enabled: show anything at all.
        every_s: off a terminal, the least seconds between two log lines (0: a line per step); the last step
            always logs.
        stream: where to write (default: standard error, as tqdm).
    """

    def __init__(
        self,
        total: int,
        desc: str,
        unit: str = "it",
        initial: int = 0,
        enabled: bool = True,
        every_s: float = 60.0,
        stream: TextIO | None = None,
    ) -> None:
        self.total, self.desc, self.unit, self.n = total, desc, unit, initial
        self.stream = sys.stderr if stream is None else stream
        self.enabled, self.every_s, self.initial = enabled, every_s, initial
        self.started = self.last = time.perf_counter()
        self.postfix: dict[str, Any] = {}
        self.bar = None
        if enabled and self.stream.isatty():
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, initial=initial, desc=desc, unit=unit, file=self.stream)

    def update(self, n: int = 1, **postfix: Any) -> None:
        """``n`` more steps done; ``postfix`` (e.g. ``split="test-3"``, ``score=41.2``) is shown beside them."""
        self.n += n
        self.postfix.update(postfix)
        if self.bar is not None:
            if postfix:
                self.bar.set_postfix({k: _text(v) for k, v in self.postfix.items()}, refresh=False)
            self.bar.update(n)
            return
        now = time.perf_counter()
        if self.enabled and (now - self.last >= self.every_s or self.n >= self.total):
            self.last = now
            print(self.line(now), file=self.stream, flush=True)

    def line(self, now: float | None = None) -> str:
        """The log line of the work so far: ``desc: n/total unit (pct%), elapsed, ETA; key=value ...``."""
        now = time.perf_counter() if now is None else now
        elapsed, done = now - self.started, self.n - self.initial
        left = (self.total - self.n) * elapsed / done if done > 0 else float("nan")
        pct = 100.0 * self.n / self.total if self.total else 100.0
        text = f"{self.desc}: {self.n}/{self.total} {self.unit} ({pct:.0f}%), {_duration(elapsed)} elapsed"
        text += f", ETA {_duration(left)}" if self.n < self.total else ""
        if self.postfix:
            text += "; " + ", ".join(f"{k}={_text(v)}" for k, v in self.postfix.items())
        return text

    def grow(self, n: int) -> None:
        """``n`` more steps to do than planned (jobs that a finished job makes ready)."""
        self.total += n
        if self.bar is not None:
            self.bar.total = self.total
            self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _text(value: Any) -> str:
    return f"{value:.1f}" if isinstance(value, float) else str(value)


def _duration(seconds: float) -> str:
    if seconds != seconds:  # NaN: no rate yet
        return "?"
    minutes, s = divmod(round(seconds), 60)
    hours, m = divmod(minutes, 60)
    return f"{hours}:{m:02d}:{s:02d}" if hours else f"{m}:{s:02d}"
