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
