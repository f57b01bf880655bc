"""The whole run's clock: what a user waits for, from the process's start to the last output written.

``summary.run`` (``hcm run``): ``startup_s`` (the interpreter, imports, the scene and the compiled kernels its
reduced-order plant and error estimate call, ``cosim.run.load_code``, up to the simulation's start), ``simulate_s``
(building the blocks and the master's run; a kernel not loaded before, on its first call), ``error_estimate_s``
(the error estimate's time after the run; a reduced-order scene's is made while the plot worker draws),
``output_s`` (time series, plot, logs; not the estimate, and not summary.json itself, written last),
``wall_time_s`` (all of it), ``real_time_factor = sim_time_s / wall_time_s``.
"""

import os
import time


INTERPRETER_START_MAX_S = 5.0
"""Longest plausible time from the process's start to this module's import (the interpreter and ``site`` starting,
cosim/cli.py imports it first). A process older than that was another program first: a shell that exec'd ``hcm`` as
the last command of ``bash -c 'pip install -e . && hcm run ...'`` passes on its own start time, the install's
minute included. Then the clock starts at this module's import instead."""


def process_start():
    """``time.perf_counter()`` at this process's start (Linux: /proc), or at this module's import where /proc is
    missing or says the process started long before its interpreter (INTERPRETER_START_MAX_S)."""
    try:
        with open("/proc/self/stat") as f:
            started_ticks = float(f.read().rsplit(")", 1)[1].split()[19])   # field 22: start time after boot
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
        age = uptime - started_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return _IMPORTED
    start = time.perf_counter() - max(age, 0.0)
    return _IMPORTED if _IMPORTED - start > INTERPRETER_START_MAX_S else min(start, _IMPORTED)


_IMPORTED = time.perf_counter()


def finish(summary, started, simulate_from, output_from, waited=0.0):
    """Fill ``summary['run']``'s whole-run times (s) now, as the last output but summary.json is written;
    ``waited``: the part of the output phase spent on the error estimate (``error_estimate_s``)."""
    now = time.perf_counter()
    run = summary["run"]
    wall = now - started
    run.update(startup_s=simulate_from - started, output_s=now - output_from - waited, wall_time_s=wall,
               real_time_factor=run["sim_time_s"] / wall if wall > 0 else None)
    return summary
