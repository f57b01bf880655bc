"""Where the master's recorded rows go: kept in memory, or streamed to the CSV as the run goes.

The master records one row (the ``MasterSettings.record`` outputs) per accepted communication point. It asks its
recorder for two lists, ``times, rows = recorder.open(names, expected_rows)``, appends each point's time and then
its row, and at the end calls ``recorder.close() -> (time array, {name: array})``, the signals it keeps. A recorder
with ``add_table(times, table)`` is handed the rows of a span of points as one float array instead (the master's
spans, ``cosim.master``), after the rows appended before it.

* :class:`MemoryRecorder` (the default) keeps every row: fine for the runs tests and scripts make.
* :class:`StreamingRecorder` writes each row to ``timeseries.csv`` (in the output folder being written) in chunks,
  and keeps only what the summary needs (``keep``) at full resolution, plus a plot's worth of every column: a
  min/max envelope of :data:`PLOT_BINS` bins, or every row when the run has at most :data:`FULL_ROWS` of them.
  Its memory is then ``8 (len(keep) + 1)`` bytes per point instead of a Python list of floats per row
  (``benchmarks/long_run_memory.py`` measures both). With ``path=None`` it writes nothing (an error-check pass).
  With ``hold_short=True`` a run it keeps whole anyway (at most :data:`FULL_ROWS` rows) is not streamed: its CSV is
  written at once by :meth:`StreamingRecorder.write_held`, after the run (``hcm run`` writes it while its plot is
  drawn, instead of formatting rows while it simulates).

The CSV it writes is byte for byte what :func:`cosim.output.write_timeseries` writes from memory (one row format,
:func:`format_rows`).
"""

import csv
import math
import shutil
from pathlib import Path

import numpy as np

from cosim.errors import ConfigError

CHUNK_ROWS = 4096
"""Rows buffered before they are written out and folded into the kept arrays."""

FULL_ROWS = 50_000
"""Up to this many rows the streaming recorder keeps every column (the plot then shows every point)."""

PLOT_BINS = 4000
"""Bins of the plot's min/max envelope for longer runs: two points per bin, well above a plot's pixel width."""

BYTES_PER_VALUE = 9.0
"""Mean bytes of one CSV value with its comma, before any row is written (the shipped scenes: 7.5 to 9.8)."""

SPACE_MARGIN = 2.0
"""A run starts only if the disk has this times the projected CSV size free: a value takes at most 18 bytes
(``-1.23456789012e-05,``), twice :data:`BYTES_PER_VALUE`."""


def format_rows(t, block):
    """CSV lines of ``timeseries.csv`` (csv's ``\\r\\n`` ends), one per time in ``t``: the time, then the row of the
    (n, columns) ``block``, SI values with 12 significant digits.

    One ``%`` format per row on Python floats: formatting each numpy value on its own took three times as long, and
    was a tenth of a recorded run. ``%.12g`` prints what ``f"{x:.12g}"`` prints.
    """
    table = np.column_stack((t, block))
    line = ",".join(["%.12g"] * table.shape[1]) + "\r\n"
    return "".join([line % tuple(r) for r in table.tolist()])


class MemoryRecorder:
    """Keeps every recorded row in memory: rows as they are appended, tables as they are added, in order."""

    def open(self, names, expected_rows=None):
        self.names = tuple(names)
        self.times, self.rows = [], []
        self._parts = []                  # (times, {name: column}) of the rows and tables so far, in order
        return self.times, self.rows

    def add_table(self, times, table):
        """The rows of ``table`` (a float array, a column per name) at ``times``, after the rows appended so far."""
        self._take_rows()
        self._parts.append((np.asarray(times, dtype=float), dict(zip(self.names, np.asarray(table).T))))

    def _take_rows(self):
        if self.times:
            columns = list(zip(*self.rows)) if self.rows and self.rows[0] else [()] * len(self.names)
            self._parts.append((np.asarray(self.times), {n: np.asarray(c) for n, c in zip(self.names, columns)}))
            del self.times[:], self.rows[:]

    def close(self):
        self._take_rows()
        if len(self._parts) != 1:           # joined once: closed again (read again), the same arrays
            parts = self._parts or [(np.asarray([]), {n: np.asarray([]) for n in self.names})]
            self._parts = [(np.concatenate([t for t, _ in parts]),
                            {n: np.concatenate([c[n] for _, c in parts]) for n in self.names})]
        return self._parts[0]

    def abort(self):
        self.times, self.rows, self._parts = [], [], []


class _Rows(list):
    """The master's row list: every :data:`CHUNK_ROWS` appended rows it hands itself to ``drain``."""

    def __init__(self, drain):
        super().__init__()
        self._drain = drain

    def append(self, row):
        super().append(row)
        if len(self) >= CHUNK_ROWS:
            self._drain()

    def __iadd__(self, rows):
        super().extend(rows)
        if len(self) >= CHUNK_ROWS:
            self._drain()
        return self

    extend = __iadd__


class StreamingRecorder:
    """Streams rows to a CSV and keeps the ``keep`` signals (full resolution) and a plot envelope of all.

    ``path``: the CSV to write (None: write nothing). :attr:`header` maps record names to CSV column names (set by
    whoever knows the units, before the run; by default the record names); columns are written in record order.
    ``label`` names the output in messages (``--out DIR``). ``on_columns(names)``: told the run's column names once
    they are known, before the first row (``hcm run``'s plot worker lays out its figure then). ``hold_short``: a run
    of at most :data:`FULL_ROWS` rows (kept whole for the plot) is written by :meth:`write_held` once it is over
    (:attr:`held` is then true from ``open`` on), not streamed.
    """

    def __init__(self, path=None, keep=(), label=None, on_columns=None, hold_short=False):
        self.path, self.keep_names = (None if path is None else Path(path)), tuple(keep)
        self.label = label or str(path)
        self.on_columns = on_columns
        self.hold_short = hold_short
        self.held = False
        self.header = None
        self.plot = None            # (time array, {name: array}) after close: what a plot of the run needs
        self.expected = None
        self.rows_seen = self.bytes_written = 0

    def twin(self):
        """A recorder for another pass of the same run (the error check): same ``keep``, writes nothing."""
        return StreamingRecorder(None, self.keep_names)

    def expected_bytes(self):
        """The CSV's projected size, bytes: measured so far, or from :data:`BYTES_PER_VALUE` before any row."""
        if self.path is None or not self.expected:
            return 0
        if self.rows_seen:
            return self.bytes_written * self.expected / self.rows_seen
        return self.expected * (len(self.written) + 1) * BYTES_PER_VALUE

    def open(self, names, expected_rows=None):
        self.names = tuple(names)
        header = self.header or {n: n for n in self.names}
        self.written = [i for i, n in enumerate(self.names) if n in header]
        self.expected = expected_rows
        self.full = expected_rows is None or expected_rows <= FULL_ROWS
        keep = self.names if self.full else self.keep_names
        self.kept = [(i, n) for i, n in enumerate(self.names) if n in keep]
        self.stride = 1 if self.full else math.ceil(expected_rows / PLOT_BINS)
        self._kept = _Columns(1 + len(self.kept), expected_rows or CHUNK_ROWS)   # time, then the kept signals
        self._kept_index = [i for i, _ in self.kept]
        self._envelope = []                          # (times, values) per bin, in order
        self._pending = None                         # rows of an unfinished envelope bin
        self.rows_seen = self.bytes_written = 0
        self._file = None
        self._columns_row = ["time_s", *(header[self.names[i]] for i in self.written)]
        self.held = self.hold_short and self.full and self.path is not None
        if self.path is not None:
            self._check_space()
            if not self.held:
                self._file = self._open_csv()
        self.times, self.rows = [], _Rows(self._drain)
        return self.times, self.rows

    def _open_csv(self):
        f = open(self.path, "w", newline="", encoding="utf-8")
        csv.writer(f).writerow(self._columns_row)
        return f

    def write_held(self):
        """Write the CSV of a run held back (:attr:`held`), after :meth:`close`: the same bytes as streaming it."""
        if not self.held:
            return
        time, kept = self.plot
        with self._open_csv() as f:
            f.write(format_rows(time, np.column_stack([kept[self.names[i]] for i in self.written])
                                if self.written else np.empty((len(time), 0))))
            self.bytes_written = f.tell()
        self.held = False

    def _check_space(self):
        """Refuse up front a time series that the disk cannot hold (with :data:`SPACE_MARGIN` to spare)."""
        need = self.expected_bytes()
        free = shutil.disk_usage(self.path.parent).free
        if need * SPACE_MARGIN > free:
            raise ConfigError(f"{self.label}: timeseries.csv needs about {_size(need)} for {self.expected:,} "
                              f"points and {_size(free)} is free there; shorten duration_s, lengthen "
                              f"macro_step_ms, or write elsewhere")

    def add_table(self, times, table):
        """The rows of ``table`` (a float array, a column per name) at ``times``, after the rows appended so far."""
        self._drain()
        self._take(np.asarray(times, dtype=float), np.asarray(table, dtype=float))

    def _drain(self):
        n = min(len(self.times), len(self.rows))
        if n == 0:
            return
        t = np.asarray(self.times[:n], dtype=float)
        block = np.asarray(self.rows[:n], dtype=float).reshape(n, len(self.names))
        del self.times[:n], self.rows[:n]
        self._take(t, block)

    def _take(self, t, block):
        """Write the rows of ``block`` at ``t`` out and fold them into what is kept."""
        n = len(t)
        if self._file is not None:
            self._file.write(format_rows(t, block[:, self.written]))
            self.bytes_written = self._file.tell()
        self._kept.add(t, block[:, self._kept_index])
        if not self.full:
            self._fold_envelope(t, block)
        self.rows_seen += n

    def _fold_envelope(self, t, block):
        """Add rows to the plot envelope: per bin of ``stride`` rows, each column's min and max in time order."""
        if self._pending is not None:
            t = np.concatenate([self._pending[0], t])
            block = np.concatenate([self._pending[1], block])
        whole = len(t) // self.stride * self.stride
        self._pending = (t[whole:], block[whole:]) if whole < len(t) else None
        if whole:
            self._envelope.append(_envelope(t[:whole], block[:whole], self.stride))

    def close(self):
        """Write what is left, close the CSV; return (time, kept signals) and set :attr:`plot`."""
        self._drain()
        if self._file is not None:
            self._file.close()
            self._file = None
        columns = self._kept.rows()
        time = columns[0]
        kept = {name: columns[k + 1] for k, (_, name) in enumerate(self.kept)}
        self._kept = None
        if self.full:
            self.plot = (time, kept)
        else:
            if self._pending is not None:
                self._envelope.append(_envelope(*self._pending, len(self._pending[0])))
            t = np.concatenate([e[0] for e in self._envelope])
            values = np.concatenate([e[1] for e in self._envelope])
            self.plot = (t, {name: values[:, i] for i, name in enumerate(self.names)})
            self._envelope = None
        return time, kept

    def abort(self):
        """Close the CSV without finishing (the output folder it is in is then discarded)."""
        if self._file is not None:
            self._file.close()
            self._file = None


def _envelope(t, block, stride):
    """Two points per bin of ``stride`` rows: the first and last time, with each column's min and max in the
    order they occurred."""
    bins = len(t) // stride
    t = t[:bins * stride].reshape(bins, stride)
    v = block[:bins * stride].reshape(bins, stride, -1)
    lo, hi = v.min(axis=1), v.max(axis=1)
    lo_first = v.argmin(axis=1) <= v.argmax(axis=1)
    first = np.where(lo_first, lo, hi)
    second = np.where(lo_first, hi, lo)
    times = np.column_stack([t[:, 0], t[:, -1]]).ravel()
    values = np.stack([first, second], axis=1).reshape(2 * bins, -1)
    return times, values


class _Columns:
    """Float columns grown by doubling, stored column by column: each kept signal is one contiguous array, and no
    list of chunks is concatenated (which would need twice the memory) at the end."""

    def __init__(self, columns, capacity):
        self.data = np.empty((columns, max(int(capacity), 1)))
        self.n = 0

    def add(self, t, block):
        need = self.n + len(t)
        if need > self.data.shape[1]:
            grown = np.empty((self.data.shape[0], max(need, 2 * self.data.shape[1])))
            grown[:, :self.n] = self.data[:, :self.n]
            self.data = grown
        self.data[0, self.n:need] = t
        self.data[1:, self.n:need] = block.T
        self.n = need

    def rows(self):
        """The columns filled so far (views)."""
        return self.data[:, :self.n]


def _size(n):
    return f"{n / 1e9:.1f} GB" if n >= 1e9 else f"{n / 1e6:.1f} MB"

