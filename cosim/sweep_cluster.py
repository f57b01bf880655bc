"""Running a sweep's samples on dask.distributed: worker processes on this machine (a ``LocalCluster``) by default,
or the cluster of a running scheduler (``--scheduler tcp://HOST:PORT``; its workers need this package installed).

The samples are submitted as tasks (``cosim.sweep.run_sample`` on the sample's validated scene); results are taken
as they complete and recorded in the journal at once, so an interruption loses at most the samples in flight.
"""

import sys
import time

SUBMIT_AHEAD = 4
"""Tasks kept queued per worker thread: enough to keep the workers busy, few enough that an interruption loses
little and the client's memory stays small on a long sweep."""
CONNECT_TIMEOUT_S = 30.0
"""How long dask's client may take to join a scheduler that accepted the connection, s."""
PROBE_TIMEOUT_S = 5.0
"""How long a ``tcp://`` scheduler's port may take to accept a plain TCP connection, s: a port nobody listens on
is refused at once, an unreachable host fails after this, not after dask's 30 s of retries."""


def client_for(scheduler=None, workers=None):
    """A dask Client: to ``scheduler`` (an address), or to a new LocalCluster of ``workers`` processes (default: one
    per core), one thread each (the plant is single-threaded), no dashboard. Returns (client, cluster or None)."""
    from cosim.errors import InterfaceError

    if scheduler is not None:
        from distributed import Client
        try:
            _probe(scheduler)
            return Client(scheduler, timeout=CONNECT_TIMEOUT_S), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise InterfaceError(f"--scheduler {scheduler}: cannot connect to a dask scheduler there ({exc})") from None
    if _workers_fork_from_a_server():
        _start_server()                          # before distributed's import here: the two import side by side
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                           host="127.0.0.1", silence_logs=40)
    return Client(cluster), cluster


START_METHOD = "forkserver"
"""How the local cluster's worker processes start, where the platform has it and the user has not chosen (dask's
``distributed.worker.multiprocessing-method``). dask's default, ``spawn``, starts each worker as a new interpreter
that imports distributed and numpy anew; ``forkserver`` imports them once, in one server process, and forks each
worker from it (distributed preloads its own requirements there). A 2x2 sweep of the 0.2 s snap on two workers
(results.csv the same but each sample's wall_s, worker and finished_utc): 2.44 s and 2.83 s of CPU instead of 2.77 s
and 3.48 s (1.14x and 1.23x less; medians of two runs of benchmarks/sweep_start.py, 5 and 8 alternating sweeps
each), in the same wall time within the noise (0.95x and 1.03x: on two cores the spawned workers imported side by
side, the server alone, after this process; it now starts first and imports beside it, :func:`_start_server`)."""


def _workers_fork_from_a_server():
    """Set :data:`START_METHOD` for the workers dask starts here, unless the user's dask configuration (its files,
    ``DASK_DISTRIBUTED__WORKER__MULTIPROCESSING_METHOD``) names a method: theirs is kept. Returns whether it set it."""
    import multiprocessing

    import dask.config

    key = "distributed.worker.multiprocessing-method"
    if START_METHOD not in multiprocessing.get_all_start_methods():
        return False
    if dask.config.get(key, default=None, config=dask.config.collect()) is not None:
        return False
    dask.config.set({key: START_METHOD})
    return True


SERVER_PRELOAD = ("distributed", "numpy")
"""What the forkserver imports before it forks the first worker: distributed (dask, msgpack, cloudpickle, tornado
and toolz come with it) and numpy, which the plant's workers use. distributed, starting the server itself
(``distributed.utils.get_mp_context``), would also preload pandas and lz4 where they are installed; a sweep's worker
needs neither, and one that did would import it itself. Once this server runs, distributed's own
``set_forkserver_preload`` changes nothing in it."""


def _start_server():
    """Start the forkserver now, with :data:`SERVER_PRELOAD`. dask starts it with the first worker, after this
    process has imported distributed; started first, the server imports beside this process. A 2x2 sweep of the
    0.2 s snap on two workers: 1.68-2.10 s instead of 1.89-2.54 s, the same CPU (medians of three runs of eight
    alternating sweeps, `benchmarks/sweep_start.py --baseline`), results.csv the same but each sample's wall_s, worker
    and finished_utc."""
    import multiprocessing.forkserver

    multiprocessing.forkserver.set_forkserver_preload(list(SERVER_PRELOAD))
    multiprocessing.forkserver.ensure_running()


def _probe(address):
    """Raise OSError at once when a ``tcp://HOST:PORT`` address accepts no TCP connection (other protocols: no-op)."""
    import socket
    from urllib.parse import urlsplit

    parts = urlsplit(address)
    if parts.scheme != "tcp" or parts.hostname is None or parts.port is None:
        return
    with socket.create_connection((parts.hostname, parts.port), timeout=PROBE_TIMEOUT_S):
        pass


def run(client, scene_path, plan, journal, progress=None):
    """Run every sample of ``plan`` not yet in ``journal``; record each as it finishes. Returns the wall time, s."""
    from distributed import as_completed

    from cosim import sweep

    t0 = time.perf_counter()
    todo = [i for i in range(plan.samples) if i not in journal.done]
    slots = max(1, SUBMIT_AHEAD * max(1, sum(client.nthreads().values())))
    pending = iter(todo)
    futures = as_completed(with_results=False)
    rows = {}                                     # task key -> the sample's row before it ran

    def submit_next():
        for i in pending:
            scene, row = sweep.build_sample(scene_path, plan, i)
            if scene is None:                     # refused here: recorded, nothing to run
                _finish(journal, progress, row)
                continue
            fut = client.submit(sweep.run_sample, scene, row, pure=False, key=f"hcm-sweep-{i}-{journal.key[:12]}")
            rows[fut.key] = row
            futures.add(fut)
            return True
        return False

    for _ in range(slots):
        if not submit_next():
            break
    for fut in futures:
        try:
            row = fut.result()
        except Exception as exc:                 # the worker died or the task could not run: the sample's error
            row = {**rows[fut.key], "status": "failed", "error": f"{type(exc).__name__}: {exc}"}
        rows.pop(fut.key, None)
        fut.release()
        _finish(journal, progress, row)
        submit_next()
    return time.perf_counter() - t0


def _finish(journal, progress, row):
    journal.record(row)
    if progress is not None:
        progress.update(len(journal.done), sum(r.get("status") != "ok" for r in journal.done.values()))


class Bar:
    """Samples done against the total on stderr: a redrawn bar on a terminal, a line every LINE_S off one."""

    LINE_S = 5.0

    def __init__(self, total, done=0, stream=None):
        self.total, self.stream = total, stream or sys.stderr
        self.tty = self.stream.isatty()
        self.start = self._last = time.perf_counter()
        self.first = done
        self._drawn = False

    def update(self, done, failed):
        now = time.perf_counter()
        if not self.tty and now - self._last < self.LINE_S and done < self.total:
            return
        self._last = now
        rate = (done - self.first) / max(now - self.start, 1e-9)
        eta = (self.total - done) / rate if rate > 0 else float("nan")
        text = f"sweep: {done}/{self.total} samples, {failed} failed, {now - self.start:.0f} s, eta {eta:.0f} s"
        if self.tty:
            width = 30
            filled = round(width * done / max(self.total, 1))
            self.stream.write(f"\rsweep |{'#' * filled}{'.' * (width - filled)}| {text[7:]}\x1b[K")
            self._drawn = True
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self):
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()
