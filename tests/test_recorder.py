"""The master's recorders and the run's progress: streaming writes what memory would, keeps only what it must,
and a long run says what it will cost and that it is alive.
"""

import io
import math

import numpy as np
import pytest

from cosim import progress as progress_mod
from cosim import recorder as rec
from cosim.blocks import Portless, PythonBlock
from cosim.errors import ConfigError
from cosim.master import Diagram, Master, MasterSettings
from cosim.output import write_timeseries


class Source(Portless):
    """Outputs a = sin(2 pi t) with a one-point spike at step 37, b = t (a block with no inputs)."""

    OUTPUTS = ("a", "b")

    def __init__(self):
        self.t, self.k = 0.0, 0

    def do_step(self, t, h):
        self.t, self.k = t + h, self.k + 1

    def output(self, name):
        if name == "b":
            return self.t
        return 5.0 if self.k == 37 else math.sin(2 * math.pi * self.t)


def run(recorder, stop=0.25, step=1e-3):
    diagram = Diagram()
    diagram.add(PythonBlock("src", Source()))
    return Master(diagram, MasterSettings(step=step, stop_time=stop, record=("src.a", "src.b"))).run(recorder)


@pytest.fixture
def small_chunks(monkeypatch):
    """Chunks of 7 rows, every column kept only up to 10 rows, a 13-bin envelope: the long-run path on 251 rows."""
    monkeypatch.setattr(rec, "CHUNK_ROWS", 7)
    monkeypatch.setattr(rec, "FULL_ROWS", 10)
    monkeypatch.setattr(rec, "PLOT_BINS", 13)


def csv_from_memory(path, result):
    write_timeseries(path, result.time, {n: ("1", v) for n, v in result.signals.items()})


@pytest.mark.parametrize("chunks", [False, True])
def test_streamed_csv_is_byte_for_byte_the_in_memory_one(tmp_path, request, chunks):
    if chunks:
        request.getfixturevalue("small_chunks")
    memory = run(None)
    csv_from_memory(tmp_path / "memory.csv", memory)
    streamed = run(rec.StreamingRecorder(tmp_path / "streamed.csv", keep=("src.a",)))
    assert (tmp_path / "streamed.csv").read_bytes() == (tmp_path / "memory.csv").read_bytes()
    np.testing.assert_array_equal(streamed.time, memory.time)
    np.testing.assert_array_equal(streamed.signals["src.a"], memory.signals["src.a"])
    assert set(streamed.signals) == ({"src.a"} if chunks else {"src.a", "src.b"})   # a long run keeps only `keep`


@pytest.mark.parametrize("chunks", [False, True])
def test_a_short_run_held_back_is_written_after_it_the_same_and_a_long_one_streams(tmp_path, request, chunks):
    # hold_short (hcm run): a run kept whole anyway is not formatted while it simulates; its CSV is written by
    # write_held once it is over, the bytes streaming would have written. A long run streams as before.
    if chunks:
        request.getfixturevalue("small_chunks")
    csv_from_memory(tmp_path / "memory.csv", run(None))
    recorder = rec.StreamingRecorder(tmp_path / "held.csv", keep=("src.a",), hold_short=True)
    run(recorder)
    assert recorder.held is not chunks and (tmp_path / "held.csv").exists() is chunks
    recorder.write_held()
    assert not recorder.held
    assert (tmp_path / "held.csv").read_bytes() == (tmp_path / "memory.csv").read_bytes()


@pytest.mark.parametrize("chunks", [False, True])
def test_a_table_of_rows_records_as_the_rows_would(tmp_path, request, chunks):
    # The master hands a span's rows as one table (add_table), after rows appended one by one: every recorder keeps
    # and writes what the rows alone would have given, in order.
    if chunks:
        request.getfixturevalue("small_chunks")
    names = ("src.a", "src.b")
    t = np.arange(40) * 1e-3
    rows = np.column_stack([np.sin(t * 7.0), t]).tolist()

    def record(recorder, tables):
        times, kept = recorder.open(names, len(t))
        for lo, hi, as_table in tables:
            if as_table:
                recorder.add_table(t[lo:hi], np.array(rows[lo:hi]))
            else:
                for k in range(lo, hi):
                    times.append(float(t[k]))
                    kept.append(rows[k])
        return recorder.close()

    pieces = [(0, 3, False), (3, 23, True), (23, 25, False), (25, 40, True)]
    by_rows = record(rec.MemoryRecorder(), [(0, 40, False)])
    mixed = record(rec.MemoryRecorder(), pieces)
    np.testing.assert_array_equal(mixed[0], by_rows[0])
    for name in names:
        np.testing.assert_array_equal(mixed[1][name], by_rows[1][name])
    csv_from_memory(tmp_path / "memory.csv", type("R", (), {"time": by_rows[0], "signals": by_rows[1]}))
    for hold in (False, True):
        streaming = rec.StreamingRecorder(tmp_path / f"s{hold}.csv", keep=("src.a",), hold_short=hold)
        time, kept = record(streaming, pieces)
        streaming.write_held()
        assert (tmp_path / f"s{hold}.csv").read_bytes() == (tmp_path / "memory.csv").read_bytes()
        np.testing.assert_array_equal(time, by_rows[0])
        np.testing.assert_array_equal(kept["src.a"], by_rows[1]["src.a"])


def test_a_long_run_never_holds_more_than_a_chunk(tmp_path, small_chunks, monkeypatch):
    held = []
    drain = rec.StreamingRecorder._drain

    def spy(self):
        held.append(len(self.rows))
        drain(self)

    monkeypatch.setattr(rec.StreamingRecorder, "_drain", spy)
    run(rec.StreamingRecorder(tmp_path / "s.csv", keep=()))
    assert max(held) <= rec.CHUNK_ROWS and sum(held) == 251


def test_the_plot_envelope_keeps_every_bins_extremes(tmp_path, small_chunks):
    recorder = rec.StreamingRecorder(tmp_path / "s.csv", keep=())
    memory = run(None)
    run(recorder)
    t, columns = recorder.plot
    stride = math.ceil(251 / rec.PLOT_BINS)
    assert len(t) == 2 * math.ceil(251 / stride)               # two points per bin, the last bin partial
    a = memory.signals["src.a"]
    assert columns["src.a"].max() == a.max() == 5.0            # the one-point spike survives decimation
    assert columns["src.a"].min() == a.min()
    for k in range(len(t) // 2):                                # each bin: its own min and max, in time order
        chunk = a[k * stride:(k + 1) * stride]
        pair = columns["src.a"][2 * k:2 * k + 2]
        assert sorted(pair) == [chunk.min(), chunk.max()]
        assert t[2 * k] == memory.time[k * stride]


def test_an_error_check_pass_writes_nothing(tmp_path):
    twin = rec.StreamingRecorder(tmp_path / "s.csv", keep=("src.a",)).twin()
    result = run(twin)
    assert list(tmp_path.iterdir()) == [] and twin.path is None and set(result.signals) == {"src.a", "src.b"}


def test_a_time_series_the_disk_cannot_hold_is_refused_before_the_run(tmp_path, monkeypatch):
    class Usage:
        free = 1000
    monkeypatch.setattr(rec.shutil, "disk_usage", lambda path: Usage)
    with pytest.raises(ConfigError, match=r"--out o: timeseries.csv needs about .* for 251 points"):
        run(rec.StreamingRecorder(tmp_path / "s.csv", label="--out o"))
    assert list(tmp_path.iterdir()) == []


def test_the_size_estimate_is_measured_once_rows_are_written(tmp_path):
    recorder = rec.StreamingRecorder(tmp_path / "s.csv")
    run(recorder)
    assert recorder.expected_bytes() == pytest.approx((tmp_path / "s.csv").stat().st_size, rel=0.01)


# --- progress ----------------------------------------------------------------------------------------------------
class Clock:
    def __init__(self):
        self.now = 1000.0

    def __call__(self):
        return self.now


class BigRecorder:
    """What Progress reads of a recorder: points expected and the projected CSV size."""

    expected = 7_200_001

    def expected_bytes(self):
        return 2.4e9


def drive(mode, duration, rate, wall, monkeypatch, recorder=None, then="", first_step_s=None, ends=""):
    """Step a Progress for ``wall`` s of wall time at ``rate`` simulated s per wall s; return what it printed.
    ``first_step_s``: the first step's wall time instead (the kernels compiling)."""
    clock = Clock()
    monkeypatch.setattr(progress_mod.time, "perf_counter", clock)
    stream = io.StringIO()
    bar = progress_mod.Progress(duration, "run", mode, stream=stream, recorder=recorder, then=then, ends=ends)
    dt = 0.05
    for k in range(int(wall / dt)):
        clock.now += first_step_s if k == 0 and first_step_s else dt
        bar.do_step(k * dt * rate, dt * rate)
    bar.close()
    return stream.getvalue()


def test_off_a_terminal_a_line_every_few_seconds_and_the_cost_up_front(monkeypatch):
    text = drive("lines", 3600.0, 2.0, 21.0, monkeypatch, BigRecorder(), then="then the error check")
    lines = text.splitlines()
    assert lines[0] == "run: 3600 s simulated, 7,200,001 points; timeseries.csv about 2.4 GB"
    assert lines[1] == "run: about 30.0 min for 3600 s simulated (2 x real time so far); then the error check"
    progress = lines[2:]
    assert len(progress) == int(21.0 / progress_mod.LINE_INTERVAL_S)       # every LINE_INTERVAL_S, no more
    assert progress[0].startswith("run: 10.100/3600 sim s (0.3 %), 5 s elapsed, about 29.9 min left")
    assert "\r" not in text


def test_a_run_that_may_end_early_says_its_cost_is_an_upper_bound(monkeypatch):
    """A scene that ends at its pull-out ([pull] end_at_pull_out) may stop long before duration_s: its size and
    time estimate are the most it can cost, and say so."""
    lines = drive("lines", 3600.0, 2.0, 3.0, monkeypatch, BigRecorder(), ends="at the pull-out").splitlines()
    assert lines[0] == ("run: 3600 s simulated at most (the run ends at the pull-out), 7,200,001 points; "
                        "timeseries.csv about 2.4 GB")
    assert lines[1] == ("run: about 30.0 min for 3600 s simulated (2 x real time so far), less if the run ends at "
                        "the pull-out first")


def test_the_kernels_compiling_in_the_first_step_do_not_enter_the_rate(monkeypatch):
    # a first run of new code: 40 s compiling in the first step, then 2x real time; was "about 8.2 h" (the rate
    # taken from the start)
    text = drive("lines", 3600.0, 2.0, 21.0, monkeypatch, first_step_s=40.0)
    lines = text.splitlines()
    assert lines[0] == "run: 0.100/3600 sim s (0.0 %), 40 s elapsed"             # compiled: no rate, no guess
    assert lines[1] == "run: about 30.7 min for 3600 s simulated (2 x real time so far)"    # 40 s + 1800 s
    assert lines[2].endswith(", about 29.9 min left")


def test_a_short_run_off_a_terminal_prints_nothing(monkeypatch):
    assert drive("lines", 1.0, 1.0, 1.0, monkeypatch) == ""


def test_on_a_terminal_a_bar_with_the_estimate_on_its_own_line(monkeypatch):
    text = drive("bar", 3600.0, 2.0, 3.0, monkeypatch, BigRecorder())
    assert "\rrun |" in text and " sim s, " in text
    assert "\r\x1b[Krun: about 30.0 min for 3600 s simulated" in text


def test_the_progress_mode_follows_the_stream():
    class Tty(io.StringIO):
        def isatty(self):
            return True
    assert progress_mod.mode_for(None, Tty()) == "bar"
    assert progress_mod.mode_for(None, io.StringIO()) == "lines"
    assert progress_mod.mode_for(False, Tty()) is None
