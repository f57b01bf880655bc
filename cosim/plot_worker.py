"""plot.png drawn beside the simulation: a forked child imports matplotlib while the parent loads and runs the plant.

matplotlib's import is a large share of a short run's wall time, and it does not depend on the run: on a machine
with a second core the child pays it while the parent simulates. The parent hands over what the plot reads (a
:class:`PlotJob`) through a pipe once the run is done and waits for the child to have written the file. Where
``os.fork`` is missing, or the child fails, the plot is drawn in the parent as before: the same function either way.
A fork copies the calling thread only: a lock another thread held (malloc's, an import lock) stays locked in the
child forever, or its heap is left half-updated. So the worker forks only while the process has one thread; in a
threaded process (a rig service, a test runner's timeout thread, numba's pool) the plot is drawn in the parent.
"""

import os
import pickle
import signal
import threading
from dataclasses import dataclass


@dataclass
class PlotJob:
    """What ``cosim.plot.plot_run`` reads of a run."""

    time: object
    columns: dict
    summary: dict
    plot: tuple = None


def job(result):
    return PlotJob(result.time, result.columns, result.summary, getattr(result, "plot", None))


class PlotWorker:
    """A child process waiting to draw one plot (``draw``), or nothing on a platform without ``fork`` or in a process
    that runs other threads (see the module's docstring)."""

    def __init__(self):
        self.pid = None
        if not hasattr(os, "fork") or threading.active_count() > 1:
            return
        read, self._write = os.pipe()
        pid = os.fork()
        if pid == 0:                                 # the child: never returns
            os.close(self._write)
            os._exit(_child(read))
        os.close(read)
        self.pid = pid

    def draw(self, path, result):
        """plot.png of ``result`` at ``path``: by the child if it is there and succeeds, else here."""
        if self.pid is not None:
            data = pickle.dumps((str(path), job(result)), protocol=pickle.HIGHEST_PROTOCOL)
            try:
                with os.fdopen(self._write, "wb") as pipe:
                    pipe.write(data)
            except OSError:
                pass
            status = self._wait()
            if status == 0 and os.path.isfile(path):
                return
        from cosim.plot import plot_run
        plot_run(path, result)

    def cancel(self):
        """No plot after all (the run failed, or its command line did not parse): the child is stopped at once (it
        has written nothing: it draws only once a job arrives)."""
        if self.pid is not None:
            try:
                os.kill(self.pid, signal.SIGKILL)
            except OSError:
                pass
            try:
                os.close(self._write)
            except OSError:
                pass
            self._wait()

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


def _child(read):
    """Import the plotting code and, while the run still goes, warm it up; then draw the job that arrives (exit 0),
    or exit 1 on an empty pipe or a failure."""
    try:
        import select

        from cosim.plot import plot_run, warm_up
        if not select.select([read], [], [], 0)[0]:      # the run is still going: load the fonts meanwhile
            warm_up()
        with os.fdopen(read, "rb") as pipe:
            data = pipe.read()
        if not data:
            return 1
        path, plot_job = pickle.loads(data)
        plot_run(path, plot_job)
        return 0
    except BaseException:                # the parent draws it itself; the child must never unwind into its code
        return 1
