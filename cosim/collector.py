"""Python's garbage collector in an `hcm` process: off while the command starts, then blind to what start-up built.

A command builds tens of thousands of objects that live until it exits (modules, classes, the scene, the plant, the
FMU, the compiled kernels' entries) and makes few reference cycles while it does. CPython's collector traverses all
of them at every full collection, and once more at the interpreter's exit. In can_grasp_release that was about
30 ms while starting, 20-30 ms for one full collection during the run and 50 ms at exit: a tenth of the command.
What the gc module's documentation advises for a long-lived heap (``gc.freeze``) is done here:

- ``program_starts`` (cosim/cli.py, first thing): the collector is off while the command line is parsed and its
  verb imported, a bounded piece of work.
- ``verb_starts`` (cosim/cli.py, as the verb begins): ``gc.freeze()`` moves everything alive into the permanent
  generation, which no collection traverses, and the collector is back on for the verb's work (an hour-long bench
  session or a served rig collects its cycles as any program does). `hcm run` (SIMULATION_VERBS) keeps it off
  through its set-up, up to:
- ``simulation_starts`` (cosim/run.py, as the master starts its first run): freezes what the set-up built (the
  plant, python-can, fmpy) and turns the collector on. Once per process: a sweep's later runs are collected as
  usual.
- ``program_ends`` (cosim/cli.py, the verb returned or failed): freezes everything, so that the interpreter's last
  collection traverses nothing. The operating system frees the process's memory; every output is closed explicitly
  before (Python never promised finalizers for objects alive at exit).

Each is a no-op unless ``program_starts`` ran: a script, a tuning loop or a test that calls the bench keeps its
collector as it had it. (The plot worker, a forked child that draws one figure and exits, turns its own collector
off: cosim/plot_worker.py.)
"""

import gc

SIMULATION_VERBS = ("run",)
"""Verbs whose set-up (the scene, the plant's building, its kernels' loading or their first compilation) runs without
the collector, up to the simulation's start: a bounded piece of work. The kernels' first compilation, most of a
minute of numba on a fresh install, is the largest: it peaked at 422 MB (the demo's kernels) and 392 MB
(pneumatic_pick_tape's) against 403 MB and 356 MB with the collector on."""

_program = {"on": False, "simulating": False}


def program_starts():
    """This process is the `hcm` command: the collector is off until ``verb_starts``."""
    _program["on"] = True
    gc.disable()


def verb_starts(verb):
    """``verb`` begins: what start-up built is frozen and the collector is on; for `hcm run`
    (SIMULATION_VERBS) only once its simulation starts."""
    if _program["on"] and verb not in SIMULATION_VERBS:
        gc.freeze()
        gc.enable()


def simulation_starts():
    """The first simulation of the command begins: what its set-up built is frozen (once per process), and the
    collector is on."""
    if _program["on"] and not _program["simulating"]:
        _program["simulating"] = True
        gc.freeze()
        gc.enable()


def program_ends():
    """The command is done: the interpreter's last collection skips everything (the OS frees it)."""
    if _program["on"]:
        gc.freeze()
