"""The CPU of the processes a benchmark ran (:func:`children_cpu`), those that outlive their parents included.

``getrusage(RUSAGE_CHILDREN)`` counts the children a process has reaped, and theirs. A process orphaned before it
exits is reaped by init instead, and its CPU is counted nowhere: the forkserver that `hcm sweep`'s local cluster
starts its workers from (cosim/sweep_cluster.py) outlives the sweep by a moment, and its workers are its children.
A benchmark that makes itself their reaper (Linux's ``PR_SET_CHILD_SUBREAPER``) and waits for them counts them."""

import ctypes
import os
import resource
import time

PR_SET_CHILD_SUBREAPER = 36


def children_cpu():
    """CPU seconds (user + system) of every child this process has reaped, and of theirs."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def adopt_orphans():
    """Become the reaper of this process's orphaned descendants; False where the platform cannot (not Linux)."""
    try:
        return ctypes.CDLL(None, use_errno=True).prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def reap_orphans(timeout=30.0):
    """Wait for every child left (the adopted orphans among them), at most ``timeout`` s; how many were reaped."""
    reaped, deadline = 0, time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            break
        if pid:
            reaped += 1
        else:
            time.sleep(0.02)
    return reaped
