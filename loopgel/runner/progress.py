"""Progress of long runs: a bar with rate and ETA on a terminal, plain lines in a log.

On a terminal (stderr is a TTY) one line is redrawn with ``\\r`` at most 4 times a second; in a
log file a plain line is written every 10 % of progress or every 30 s.  Only rank 0 of an MPI
run reports (the caller passes ``enabled``).
"""

from __future__ import annotations

import os
import shutil
import sys
import time

from loopgel.core.errors import printable


def _hms(s: float) -> str:
    if s != s or s == float("inf"):
        return "--:--"
    s = int(round(s))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h:d}:{m:02d}:{sec:02d}" if h else f"{m:02d}:{sec:02d}"


class Progress:
    """``update(fraction, info)`` with fraction in [0, 1]; ``close()`` ends the line."""

    def __init__(self, label: str, enabled: bool = True, stream=None, unit: str = "point") -> None:
        self.label, self.enabled, self.unit = printable(label), enabled, unit  # (a scene's name: escaped)
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()
        self._last_draw = 0.0
        self._last_frac = -1.0
        self._drawn = False
        self.n = 0  # updates so far (accepted points): the rate

    def width(self) -> int:
        """The terminal's width in columns (COLUMNS, else the stream's terminal, else 80)."""

        try:
            cols = os.get_terminal_size(self.stream.fileno()).columns
        except (AttributeError, ValueError, OSError):
            cols = shutil.get_terminal_size((80, 24)).columns
        if os.environ.get("COLUMNS", "").isdigit():
            cols = int(os.environ["COLUMNS"])
        return max(cols, 20)

    def rate(self) -> str:
        """Seconds per update (per increment / time step / rung) so far."""
        if self.n == 0:
            return f"-- s/{self.unit}"
        return f"{(time.perf_counter() - self.t0) / self.n:.3g} s/{self.unit}"

    def update(self, frac: float, info: str = "") -> None:
        if not self.enabled:
            return
        self.n += 1
        now = time.perf_counter()
        el = now - self.t0
        frac = min(max(frac, 0.0), 1.0)
        eta = el * (1.0 - frac) / frac if frac > 1e-6 else float("nan")
        if self.tty:
            if now - self._last_draw < 0.25 and frac < 1.0:
                return
            width = self.width()
            bar = "[" + "#" * int(24 * frac) + "-" * (24 - int(24 * frac)) + "] "
            rate = f" {self.rate()}"
            for b, r in ((bar, rate), ("", rate), ("", "")):  # what fits: the bar and the rate go first
                line = f"{self.label} {b}{100 * frac:5.1f}% {_hms(el)} ETA {_hms(eta)}{r} {printable(info)}"
                if len(line) < width:
                    break
            # one column short of the terminal (no wrap), padded to it: a shorter redraw leaves
            # nothing of the longer one before it
            self.stream.write("\r" + line[:width - 1].ljust(width - 1))
            self._drawn = True
        else:
            if frac - self._last_frac < 0.1 and now - self._last_draw < 30.0 and frac < 1.0:
                return
            self.stream.write(f"{self.label}: {100 * frac:5.1f}% after {_hms(el)}, ETA {_hms(eta)}, {self.rate()}; "
                              f"{printable(info)}\n")
            self._last_frac = frac
        self._last_draw = now
        self.stream.flush()

    def note(self, text: str) -> None:
        """A message on its own line (e.g. 'compiling forms (first run only)')."""
        if not self.enabled:
            return
        if self.tty and self._drawn:
            self.stream.write("\n")
            self._drawn = False
        self.stream.write(f"{self.label}: {printable(text)}\n")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False
