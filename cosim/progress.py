"""Progress of a run on stderr, as a port-less block the master steps with the plant.

* On a terminal: a one-line bar redrawn every :data:`BAR_INTERVAL_S`.
* Off a terminal (a log file, CI, a pipe): one plain line every :data:`LINE_INTERVAL_S` of wall time, so a short
  run prints nothing and a long one shows it is alive.
* A long run says what it will cost: at its first step, when the time series will be large, the number of points
  and the size of ``timeseries.csv``; after :data:`CALIBRATION_S` of wall time, when the pass will take longer than
  :data:`LONG_RUN_S`, the time it will take, extrapolated from the rate so far.
* The rate is measured from the end of the first step, not from the start: a first run of new code compiles the
  plant's kernels in that step (about a minute), which says nothing of the rate after it.
"""

import shutil
import sys
import time

from cosim.blocks import Portless

BAR_INTERVAL_S = 0.1
LINE_INTERVAL_S = 5.0
CALIBRATION_S = 2.0
"""Wall time over which the simulation rate is measured before a time estimate is given, s."""
LONG_RUN_S = 20.0
"""A pass projected to take longer than this gets a time estimate, s of wall time."""
LARGE_OUTPUT_BYTES = 50e6
"""A time series projected to be larger than this is announced at the start, bytes."""


class Progress(Portless):
    """Reports simulated time against ``duration`` (s) on ``stream``; ``mode`` "bar" or "lines".

    ``recorder``: the run's recorder (``cosim.recorder``), for the output's size; ``then``: what follows this pass,
    e.g. "then the error check, about 2x as long", appended to the time estimate; ``ends``: when the run may end
    before ``duration``, e.g. "at the pull-out": the size and the time estimate are then upper bounds, and say so.
    """

    def __init__(self, duration, label, mode="bar", stream=None, recorder=None, then="", ends=""):
        self.duration, self.label, self.mode = duration, label, mode
        self.stream = stream or sys.stderr
        self.recorder, self.then, self.ends = recorder, then, ends
        self.interval = BAR_INTERVAL_S if mode == "bar" else LINE_INTERVAL_S
        self.width = max(10, shutil.get_terminal_size().columns - len(label) - 40)
        self.start = self._last = time.perf_counter()
        self._since = None                   # (wall s, simulated s) at the end of the first step: the rate's origin
        self._drawn = False
        self._announced = self._estimated = False

    def do_step(self, t, h):
        now = time.perf_counter()
        if self._since is None:
            self._since = (now, t + h)
        if not self._announced:
            self._announced = True
            self._announce_size()
        if not self._estimated and now - self._since[0] >= CALIBRATION_S and t + h > self._since[1]:
            self._estimated = True
            self._estimate(t + h, now)
        if now - self._last >= self.interval or (self.mode == "bar" and t + h >= self.duration):
            self._last = now
            self._draw(t + h, now)

    def _announce_size(self):
        rec = self.recorder
        points = getattr(rec, "expected", None)
        size = getattr(rec, "expected_bytes", lambda: None)()
        if points and size and size > LARGE_OUTPUT_BYTES:
            at_most = f" at most (the run ends {self.ends})" if self.ends else ""
            self._say(f"{self.label}: {self.duration:g} s simulated{at_most}, {points:,} points; "
                      f"timeseries.csv about {_bytes(size)}")

    def _rate(self, t, now):
        """Simulated s per wall s since the first step, or None before there is any."""
        wall0, t0 = self._since
        return (t - t0) / (now - wall0) if t > t0 and now > wall0 else None

    def _estimate(self, t, now):
        rate = self._rate(t, now)
        total = now - self.start + (self.duration - t) / rate
        if total > LONG_RUN_S:
            sooner = f", less if the run ends {self.ends} first" if self.ends else ""
            self._say(f"{self.label}: about {_duration(total)} for {self.duration:g} s simulated "
                      f"({rate:.3g} x real time so far){sooner}{'; ' + self.then if self.then else ''}")

    def _draw(self, t, now):
        elapsed = now - self.start
        frac = min(t / self.duration, 1.0)
        rate = self._rate(t, now)
        eta = None if rate is None else max(self.duration - t, 0.0) / rate      # None: no rate yet, no guess
        if self.mode == "bar":
            filled = round(frac * self.width)
            self.stream.write(f"\r{self.label} |{'#' * filled}{'.' * (self.width - filled)}| "
                              f"{t:.3f}/{self.duration:.3f} sim s, {elapsed:.1f} s"
                              + ("" if eta is None else f", eta {eta:.1f} s"))
            self._drawn = True
        else:
            self.stream.write(f"{self.label}: {t:.3f}/{self.duration:g} sim s ({100 * frac:.1f} %), "
                              f"{_duration(elapsed)} elapsed" + ("" if eta is None else
                                                                 f", about {_duration(eta)} left") + "\n")
        self.stream.flush()

    def _say(self, text):
        """A line of its own, above the bar if one is drawn."""
        if self.mode == "bar" and self._drawn:
            self.stream.write("\r\x1b[K")
        self.stream.write(text + "\n")
        self.stream.flush()

    def close(self):
        if self.mode == "bar" and self._drawn:
            self.stream.write("\n")
            self.stream.flush()


def mode_for(progress, stream=None):
    """The progress mode for ``run_scene(progress=...)``: None -> "bar" on a terminal, else "lines"; False -> None."""
    if progress is False:
        return None
    stream = stream or sys.stderr
    return "bar" if stream.isatty() else "lines"


def notice_compilation(stream=None):
    """One line on ``stream`` (stderr) when the plant's kernels are about to be compiled (the first run of this code
    on this machine), so that a user does not take the wait for a hang."""
    from plant_models import jit

    if not jit.cache_is_warm():
        print(f"hcm: compiling the plant's kernels for this machine, once (about a minute of CPU; kept in {jit.cache_root()})",
              file=stream or sys.stderr, flush=True)


def _duration(seconds):
    if seconds < 60:
        return f"{seconds:.0f} s"
    if seconds < 3600:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


def _bytes(n):
    for unit, size in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{n:.0f} B"
