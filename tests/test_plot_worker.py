"""cosim.plot_worker: the plot is drawn by a forked child only in a single-threaded process, else in the parent.

Each case runs in a fresh interpreter, so that whether ``cosim.plot`` was imported in the parent tells who drew."""

import subprocess
import sys
import textwrap

import pytest

PNG = b"\x89PNG\r\n\x1a\n"

SCRIPT = textwrap.dedent("""
    import sys, threading
    import numpy as np
    from cosim.plot_worker import PlotWorker, PlotJob

    if sys.argv[2] == "thread":
        stop = threading.Event()
        threading.Thread(target=stop.wait, daemon=True).start()
    worker = PlotWorker()
    forked = worker.pid is not None
    t = np.linspace(0.0, 0.1, 11)
    result = PlotJob(t, {"finger_gap": ("m", 0.03 - 0.2 * t)},
                     {"scene": {"name": "probe"}, "snap": {"t_start_s": None}, "model": {}})
    if sys.argv[2] == "announced":               # what hcm run tells the worker once the run's columns are known
        worker.prepare(["finger_gap"], (0.0, 0.1))
    elif sys.argv[2] == "misannounced":           # a layout the run then does not record: drawn afresh
        worker.prepare(["chamber_pressure", "finger_gap"], (0.0, 0.1))
    if sys.argv[2] in ("announced", "misannounced"):
        import time
        time.sleep(1.0)                          # the child lays the figure out and draws it ahead meanwhile
    worker.draw(sys.argv[1], result)
    print(forked, "cosim.plot" in sys.modules)
""")


def _draw(tmp_path, mode):
    path = tmp_path / "plot.png"
    r = subprocess.run([sys.executable, "-c", SCRIPT, str(path), mode], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert path.read_bytes()[:8] == PNG
    return r.stdout.split()


def test_a_single_threaded_process_forks_and_the_child_draws(tmp_path):
    assert _draw(tmp_path, "single") == ["True", "False"]       # forked; the parent never imported the plot code


def test_a_figure_laid_out_and_drawn_ahead_is_the_figure_drawn_at_once(tmp_path):
    once = _draw(tmp_path, "single")
    png = (tmp_path / "plot.png").read_bytes()
    for mode in ("announced", "misannounced"):
        assert _draw(tmp_path, mode) == once == ["True", "False"]
        assert (tmp_path / "plot.png").read_bytes() == png, mode


def test_a_threaded_process_does_not_fork_and_draws_itself(tmp_path):
    assert _draw(tmp_path, "thread") == ["False", "True"]


EARLY = textwrap.dedent("""
    import os, sys
    from cosim import plot_worker

    plot_worker.start_early()                  # what cosim.cli does for `hcm run` before it parses the line
    pid = plot_worker._EARLY[0].pid
    code = None
    if sys.argv[1] == "bad":
        from cosim.cli import main
        try:
            code = main(["run", "scenes/pneumatic_snap.toml"])      # no --out: refused by the parser
        except SystemExit as exc:
            code = exc.code
        plot_worker.cancel_early()             # cosim.cli's finally
    else:
        taken = plot_worker.take()
        assert taken.pid == pid and plot_worker._EARLY == []
        taken.cancel()
    try:
        os.waitpid(pid, os.WNOHANG)
        reaped = False
    except ChildProcessError:
        reaped = True
    print(pid is not None, reaped, code)
""")


def test_an_early_worker_is_taken_by_the_run_or_stopped_and_reaped():
    # cosim.cli forks the plot worker before it parses `hcm run`'s line; a line that does not parse leaves no child
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    for mode, code in (("bad", "2"), ("take", "None")):
        r = subprocess.run([sys.executable, "-c", EARLY, mode], capture_output=True, text=True, timeout=120,
                           cwd=str(root))
        assert r.returncode == 0, r.stderr
        assert r.stdout.split() == ["True", "True", code]


def test_only_the_hcm_program_forks_its_worker_before_it_parses(monkeypatch, capsys):
    # a caller of cosim.cli.main(argv) (a script, these tests) keeps its process unforked until a run takes a worker;
    # `hcm` itself (no argv: sys.argv) forks it before parsing `run`'s line
    from cosim import cli, plot_worker

    started = []
    monkeypatch.setattr(plot_worker, "start_early", lambda: started.append(True))
    monkeypatch.setattr(cli.blas, "single_threaded", lambda: None)           # the program's process-wide set-up
    monkeypatch.setattr(cli.collector, "program_starts", lambda: None)
    monkeypatch.setattr(cli.collector, "program_ends", lambda: None)
    line = ["run", "no_such_scene.toml"]                                     # no --out: refused by the parser
    with pytest.raises(SystemExit):
        cli.main(line)
    assert started == []
    monkeypatch.setattr(sys, "argv", ["hcm", *line])
    with pytest.raises(SystemExit):
        cli.main()
    assert started == [True]
    capsys.readouterr()


IMPORT = textwrap.dedent("""
    import sys, warnings
    if sys.argv[1] == "needs-3d":          # a matplotlib whose figure module will not import without its 3D axes
        import importlib.abc

        class Needs3D(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path, target=None):
                if name == "matplotlib.figure":
                    import mpl_toolkits.mplot3d
                return None
        sys.meta_path.insert(0, Needs3D())
    from cosim.plot_worker import _import_plot
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        RunFigure, plot_run, save, warm_up = _import_plot()
        warm_up()
    from matplotlib.lines import Line2D
    line = Line2D([0.0], [0.0])
    line.set(color="red", linewidth=2.0)             # set() works as ever; it only has no generated docs
    assert line.get_color() == "red" and line.get_linewidth() == 2.0
    import matplotlib
    from cosim.plot_worker import SET_DOCS_SKIPPED_UP_TO
    undocumented = Line2D.set.__doc__ is None and "__signature__" not in vars(Line2D.set)
    expected = tuple(matplotlib.__version_info__[:2]) <= SET_DOCS_SKIPPED_UP_TO    # a newer one is left as it is
    print(type(sys.modules.get("mpl_toolkits.mplot3d")).__name__, len(caught), undocumented == expected)
""")


def test_the_child_imports_matplotlib_without_its_3d_axes_unless_matplotlib_needs_them(tmp_path):
    # the plot child skips mpl_toolkits.mplot3d (a tenth of its import; the run plot has no 3D axes) and silences
    # matplotlib's warning that 3D is unavailable; a matplotlib that needs it gets it. It skips the generated
    # signature and docstring of every Artist's set() (a third of its import), and set() still works. The child's
    # PNG is the parent's (which imports matplotlib whole), byte for byte.
    def run(mode):
        r = subprocess.run([sys.executable, "-c", IMPORT, mode], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        return r.stdout.split()
    assert run("plain") == ["NoneType", "0", "True"]
    assert run("needs-3d") == ["module", "0", "True"]
    assert _draw(tmp_path, "single") == ["True", "False"]
    child = (tmp_path / "plot.png").read_bytes()
    assert _draw(tmp_path, "thread") == ["False", "True"]
    assert (tmp_path / "plot.png").read_bytes() == child


def wait_state(pid, done, timeout=10.0):
    """The state letter of process ``pid`` (/proc: "T" stopped, "Z" exited and not reaped; "gone" once reaped) as
    soon as ``done(letter)``, or when ``timeout`` (s) has passed: a signal lands when its process next runs. Also
    handed, as source, to the scripts below."""
    import time

    deadline = time.monotonic() + timeout
    while True:
        try:
            with open(f"/proc/{pid}/stat") as f:
                letter = f.read().rsplit(")", 1)[1].split()[0]
        except FileNotFoundError:
            letter = "gone"
        if done(letter) or time.monotonic() > deadline:
            return letter
        time.sleep(0.001)


PAUSED = textwrap.dedent("""
    import sys
    import numpy as np
    from cosim.plot_worker import PlotWorker, PlotJob

    def state(pid, stopped):
        return wait_state(pid, lambda letter: (letter == "T") == stopped)

    worker = PlotWorker()
    states = []
    try:
        with worker.paused():
            states.append(state(worker.pid, True))
            raise KeyError("the run failed")
    except KeyError:
        pass
    states.append(state(worker.pid, False))
    with worker.paused():
        states.append(state(worker.pid, True))
        worker.prepare(["finger_gap"], (0.0, 0.1))      # waits in the pipe while the child is stopped
    states.append(state(worker.pid, False))
    t = np.linspace(0.0, 0.1, 11)
    worker.draw(sys.argv[1], PlotJob(t, {"finger_gap": ("m", 0.03 - 0.2 * t)},
                                     {"scene": {"name": "probe"}, "snap": {"t_start_s": None}, "model": {}}))
    print(" ".join("running" if s in ("R", "S", "D") else s for s in states), "cosim.plot" in sys.modules)
""")


def _with_wait_state(script):
    import inspect

    return inspect.getsource(wait_state) + script


def test_a_paused_child_is_stopped_in_the_block_continued_after_it_and_still_draws(tmp_path):
    # hcm run simulates inside paused() when the error estimate's twin runs beside it: the child is stopped there
    # (state T), continued however the block ends (an exception too), and draws the announced figure afterwards
    path = tmp_path / "paused.png"
    r = subprocess.run([sys.executable, "-c", _with_wait_state(PAUSED), str(path)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["T", "running", "T", "running", "False"]     # the child drew it
    assert path.read_bytes()[:8] == PNG
    assert _draw(tmp_path, "announced") == ["True", "False"]
    assert (tmp_path / "plot.png").read_bytes() == path.read_bytes()    # the figure the unpaused child draws


ORPHAN = textwrap.dedent("""
    import time
    from cosim.plot_worker import PlotWorker

    worker = PlotWorker()
    with worker.paused():
        print(worker.pid, wait_state(worker.pid, lambda letter: letter == "T"), flush=True)
        time.sleep(60)                                 # killed here, with SIGKILL, by the test
""")


def test_a_worker_paused_when_its_parent_is_killed_does_not_stay_stopped():
    # a parent killed (SIGKILL) while its worker is stopped: the kernel kills the worker too (PR_SET_PDEATHSIG), where
    # no job control would send the orphaned group SIGHUP and SIGCONT (the parent here has its own session). Without
    # that guarantee the worker is never stopped (BOUND_WAIT_S), and the first check fails
    import os
    import signal

    parent = subprocess.Popen([sys.executable, "-c", _with_wait_state(ORPHAN)], stdout=subprocess.PIPE, text=True,
                              start_new_session=True)
    try:
        child, paused = parent.stdout.readline().split()
        child = int(child)
    finally:
        parent.kill()
        parent.wait()
    assert paused == "T"                               # stopped: it had said it dies with its parent (Linux)
    final = wait_state(child, lambda letter: letter in ("gone", "Z"))
    if final not in ("gone", "Z"):
        os.kill(child, signal.SIGKILL)
    assert final in ("gone", "Z")                      # exited (a zombie until its new parent reaps it)
