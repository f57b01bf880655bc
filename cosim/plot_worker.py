"""plot.png drawn beside the simulation: a forked child imports matplotlib while the parent loads and runs the plant.

matplotlib's import is a large share of a short run's wall time, and it does not depend on the run: on a machine
with a second core the child pays it while the parent simulates. Once the run's columns are known (``prepare``), the
child lays out the figure and draws it empty (``cosim.plot.RunFigure``), so that ticks and text are laid out before
the data come. The parent hands over what the plot reads (a :class:`PlotJob`) through a pipe once the run is done
and waits for the child to have written the file. Where
``os.fork`` is missing, or the child fails, the plot is drawn in the parent as before: the same function either way.
A fork copies the calling thread only: a lock another thread held (malloc's, an import lock) stays locked in the
child forever, or its heap is left half-updated. So the worker forks only while the process has one thread; in a
threaded process (a rig service, a test runner's timeout thread, numba's pool) the plot is drawn in the parent.
"""

import contextlib
import gc
import os
import pickle
import select
import signal
import threading
from dataclasses import dataclass


@dataclass
class Layout:
    """What the run records (column names) and its time span (s): what ``cosim.plot.RunFigure`` lays out."""

    signals: tuple
    span: tuple


@dataclass
class PlotJob:
    """What ``cosim.plot.plot_run`` reads of a run."""

    time: object
    columns: dict
    summary: dict
    plot: tuple = None


def job(result):
    return PlotJob(result.time, result.columns, result.summary, getattr(result, "plot", None))


BOUND_WAIT_S = 1.0
"""How long ``PlotWorker.paused`` waits, once, for the child to say whether it dies with its parent, s."""


class PlotWorker:
    """A child process waiting to draw one plot (``draw``), or nothing on a platform without ``fork`` or in a process
    that runs other threads (see the module's docstring)."""

    def __init__(self):
        self.pid = None
        self._bound, self._dies = None, False
        if not hasattr(os, "fork") or threading.active_count() > 1:
            return
        read, write = os.pipe()
        bound_r, bound_w = os.pipe()                 # the child's one byte: whether it dies with this process
        parent = os.getpid()
        pid = os.fork()
        if pid == 0:                                 # the child: never returns, nor unwinds into the caller
            code = 1
            try:
                os.close(write)
                os.close(bound_r)
                _say_bound(bound_w, _die_with(parent))
                code = _child(read)
            finally:
                os._exit(code)
        os.close(read)
        os.close(bound_w)
        self._write, self._bound = write, bound_r
        self.pid = pid

    def prepare(self, signals, span):
        """The run records ``signals`` (column names) over ``span`` (start, end in s): the child lays out the plot."""
        if self.pid is not None:
            self._send(Layout(tuple(signals), tuple(span)))

    @contextlib.contextmanager
    def paused(self):
        """The child stopped (SIGSTOP) while the ``with`` block runs, and continued after it, however it ends.

        ``hcm run`` simulates in here when the error estimate's twin runs beside the run (``cosim.run.twin_beside``):
        the two then have the two cores to themselves instead of sharing them with matplotlib's import (the demo's
        simulation plus estimate 20.1 ms against 26.7 ms, medians of 11 alternating runs; the whole run, which ends
        with the plot, 16 ms longer). Messages sent meanwhile wait in the pipe, so the job is sent after the block
        (``start_drawing``), once the child reads again. A stopped child can still be killed (``cancel``). It is
        stopped only once it has said that it dies with this process (:func:`_die_with`): elsewhere, or if it has not
        said so within ``BOUND_WAIT_S``, it goes on as it is."""
        stopped = self._dies_with_parent() and self._signal(signal.SIGSTOP)
        try:
            yield self
        finally:
            if stopped:
                self._signal(signal.SIGCONT)

    def draw(self, path, result):
        """plot.png of ``result`` at ``path``: by the child if it is there and succeeds, else here."""
        self.start_drawing(path, result)
        self.finish_drawing(path, result)

    def start_drawing(self, path, result):
        """Hand ``result`` to the child, which draws it to ``path`` while the caller goes on."""
        if self.pid is not None:
            self._send((str(path), job(result)))
            self._close()

    def finish_drawing(self, path, result):
        """Wait for the child's plot.png at ``path``; draw it here if the child is missing or failed."""
        if self.pid is not None:
            status = self._wait()
            if status == 0 and os.path.isfile(path):
                return
        from cosim.plot import plot_run
        plot_run(path, result)

    def cancel(self):
        """No plot after all (the run failed, or its command line did not parse): the child is stopped at once (it
        has written nothing: it draws only once a job arrives)."""
        if self.pid is not None:
            self._signal(signal.SIGKILL)
            self._close()
            self._wait()

    def _dies_with_parent(self):
        """Whether the child has said that the kernel kills it when this process dies (waiting for its byte up to
        ``BOUND_WAIT_S`` once: ``hcm run`` asks a tenth of a second after the fork, and finds it there)."""
        if self._bound is not None:
            ready = select.select([self._bound], [], [], BOUND_WAIT_S)[0]
            self._dies = bool(ready) and os.read(self._bound, 1) == b"1"
            os.close(self._bound)
            self._bound = None
        return self._dies

    def _signal(self, signum):
        """Send ``signum`` to the child; whether it was there to get it."""
        if self.pid is None:
            return False
        try:
            os.kill(self.pid, signum)
        except OSError:
            return False
        return True

    def _send(self, message):
        """One message to the child: its length (8 bytes) and its pickle."""
        data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
        view = memoryview(len(data).to_bytes(8, "little") + data)
        try:
            while view:
                view = view[os.write(self._write, view):]
        except OSError:                              # the child is gone: draw() then draws here
            pass

    def _close(self):
        for fd in (self._write, self._bound):
            try:
                if fd is not None:
                    os.close(fd)
            except OSError:
                pass
        self._bound = None

    def _wait(self):
        pid, self.pid = self.pid, None
        try:
            return os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])
        except ChildProcessError:
            return 1


_EARLY = []


def start_early():
    """Fork the worker now, for the ``take`` of a later ``hcm run``: ``cosim.cli`` calls this before it parses the
    command line and imports the verb, so that matplotlib's import starts a tenth of a second sooner."""
    if not _EARLY:
        _EARLY.append(PlotWorker())


def take():
    """The worker ``start_early`` forked, or a new one."""
    return _EARLY.pop() if _EARLY else PlotWorker()


def cancel_early():
    """Stop a worker ``start_early`` forked that no run took (a command line that did not parse, an error)."""
    while _EARLY:
        _EARLY.pop().cancel()


def _say_bound(fd, bound):
    """The child's byte on ``fd`` (b"1": it dies with its parent), then ``fd`` closed. A parent that has closed its
    end already (it drew without pausing) is not an error."""
    try:
        os.write(fd, b"1" if bound else b"0")
    except OSError:
        pass
    os.close(fd)


PR_SET_PDEATHSIG = 1
"""Linux's prctl option: the signal this process gets when its parent dies."""


def _die_with(parent):
    """Have the kernel kill this child when ``parent`` (its parent's pid) dies, even while it is stopped
    (``PlotWorker.paused``): a parent killed by SIGKILL (the OOM killer, ``kill -9``) in its pause would otherwise
    leave it stopped for good, where no shell's job control sends the orphaned group SIGHUP and SIGCONT. A child that
    runs reads the pipe's end instead, as before. Whether it is so: Linux's prctl; elsewhere False (and the child is
    never stopped). matplotlib imports ctypes anyway."""
    import ctypes

    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return False
    if prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL)) != 0:
        return False
    if os.getppid() != parent:                       # the parent died before the prctl
        os._exit(1)
    return True


def _child(read):
    """Import the plotting code and, while the run still goes, warm it up; lay the figure out and draw it empty when
    the layout comes (unless the job is there already); then draw the job (exit 0). Exit 1 on a pipe closed before
    a job, or a failure. It runs without the garbage collector: it draws one figure and exits, so the cycles
    matplotlib's import and the figure make die with it, and no collection traverses (and copies, page by page) the
    heap it shares with the parent; about 35 ms of the demo's critical path."""
    gc.disable()
    try:
        import select

        RunFigure, plot_run, save, warm_up = _import_plot()

        def waiting():
            return not select.select([read], [], [], 0)[0]
        if waiting():                                    # the run is still going: load the fonts meanwhile
            warm_up()
        laid_out = None
        message = _receive(read)
        if isinstance(message, Layout):
            laid_out = RunFigure(message.signals, message.span)
            laid_out.draw_ahead(stop=lambda: not waiting())
            message = _receive(read)
        if message is None:                              # closed before a job: cancelled
            return 1
        path, plot_job = message
        try:
            fig = None if laid_out is None else laid_out.fill(plot_job)
        except ValueError:                               # the run recorded other signals than announced
            fig = None
        if fig is None:
            plot_run(path, plot_job)
        else:
            save(fig, path)
        return 0
    except BaseException:                # the parent draws it itself; the child must never unwind into its code
        return 1


def _import_plot():
    """cosim.plot's RunFigure, plot_run, save and warm_up, imported with less than matplotlib imports for a user:

    * without its 3D axes where matplotlib allows it: ``matplotlib.figure`` imports ``matplotlib.projections``, which
      registers them by importing ``mpl_toolkits.mplot3d`` (about 50 ms of the child's half second, the demo's
      critical path), inside a try/except that warns and goes on. The run plot has no 3D axes. A matplotlib that
      will not import without them is imported whole.
    * without the signature and docstring matplotlib writes for the ``set()`` of every Artist subclass as it is
      defined (``Artist._update_set_signature_and_docstring``: inspecting each class's setters and their docstrings,
      70-90 ms of the child's import). The child draws one figure and exits: nothing in it reads them. ``set()``
      itself is unchanged, and so is the flag by which a subclass gets its own (see :func:`_set_undocumented`).

    Only in the child, which imports matplotlib here for the first time; the parent never runs this."""
    import sys
    import warnings

    fresh = "matplotlib" not in sys.modules
    blocked = fresh and "mpl_toolkits.mplot3d" not in sys.modules
    if blocked:
        sys.modules["mpl_toolkits.mplot3d"] = None       # import mpl_toolkits.mplot3d then raises ImportError
    if fresh:
        _set_undocumented()
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Unable to import Axes3D")
            from cosim.plot import RunFigure, plot_run, save, warm_up
    except ImportError:
        if not blocked:
            raise
        del sys.modules["mpl_toolkits.mplot3d"]
        from cosim.plot import RunFigure, plot_run, save, warm_up
    return RunFigure, plot_run, save, warm_up


SET_DOCS_SKIPPED_UP_TO = (3, 11)
"""The newest matplotlib whose ``Artist.__init_subclass__`` is known to generate ``set()``'s signature and docstring
as each class is defined (read in 3.8-3.11): :func:`_set_undocumented` changes nothing in a newer one."""


def _set_undocumented():
    """Have matplotlib's Artist subclasses defined from now on skip the signature and docstring of their ``set()``,
    which matplotlib up to :data:`SET_DOCS_SKIPPED_UP_TO` generates in ``Artist._update_set_signature_and_docstring``;
    elsewhere nothing changes. What that method does besides, marking the ``set()`` as generated
    (``__init_subclass__`` gives a subclass its own ``set()`` only when its parent's is marked), is kept."""
    import matplotlib
    import matplotlib.artist

    artist = matplotlib.artist.Artist
    if (tuple(matplotlib.__version_info__[:2]) > SET_DOCS_SKIPPED_UP_TO
            or not isinstance(artist.__dict__.get("_update_set_signature_and_docstring"), classmethod)):
        return

    def mark_only(cls):
        cls.set._autogenerated_signature = True
    artist._update_set_signature_and_docstring = classmethod(mark_only)


def _receive(fd):
    """The next message of ``PlotWorker._send`` on ``fd``, or None if the pipe closes first (unbuffered: select on
    ``fd`` then says truly whether more is waiting)."""
    def exactly(n):
        parts = []
        while n:
            part = os.read(fd, n)
            if not part:
                return None
            parts.append(part)
            n -= len(part)
        return b"".join(parts)
    head = exactly(8)
    body = None if head is None else exactly(int.from_bytes(head, "little"))
    return None if body is None else pickle.loads(body)
