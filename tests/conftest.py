"""Shared set-up of the unit tests."""

import signal

# A suite started where SIGINT is ignored (a shell's background job, nohup) hands that on to every command it starts,
# and Python installs its KeyboardInterrupt handler only where SIGINT is not ignored: the tests that stop a command
# with Ctrl-C (SIGINT) would then wait out their timeouts on a command that never heard it. Restore the default, as
# an interactive start has it; children then start with SIGINT at its default and install their handler.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def pytest_collection_finish(session):
    """Freeze what collection built (the bench's modules and the test modules, imported by every worker) out of the
    garbage collector's traversals: the tests' own objects are collected as usual (cosim/collector.py)."""
    import gc

    gc.freeze()


LONGEST_FIRST = ("hil_tests/test_pymunk_scenes.py", "tests/test_fmu.py", "tests/test_sweep.py",
                 "hil_tests/test_campaign.py", "tests/test_cli.py", "tests/test_socketcand.py",
                 "tests/test_plot_worker.py", "hil_tests/test_verify_cli.py", "tests/test_native.py",
                 "tests/test_payload.py", "tests/test_timing.py")
"""The modules that take longest (20-40, 21, 18, 14, 14, then 6-8 s each of a suite of about 190 s on two workers),
in that order: pyproject's addopts hand modules to the workers in the order of the items
(``--no-loadscope-reorder``), and with the longest first the two workers finish together instead of one waiting for
the other's last long module (8 s of a 100 s suite when xdist ordered the modules by their number of tests). A
module renamed and not renamed here would only fall back to its place in the collection:
``tests/test_suite_order.py`` fails instead."""


def pytest_collection_modifyitems(items):
    rank = {name: k for k, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid.split("::")[0], len(rank)))       # stable: the rest as collected
