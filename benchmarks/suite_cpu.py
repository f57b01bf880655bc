"""Where the test suite's CPU goes: each test's CPU time in its worker and in the processes it starts, and the floor
that total sets on the suite's wall time on this machine's cores, from one run of the suite.

Issue 8 asks for the suite in <= 90 s. On two cores the suite cannot take less than its CPU time over two, however
pytest-xdist packs it, and most of that CPU is spent in processes the tests start (`hcm` commands, valgrind, pip,
dask workers), which pytest's own ``--durations`` does not show. This script runs the suite with itself as a pytest
plugin: around each test it reads ``getrusage`` of the worker (RUSAGE_SELF) and of the worker's reaped children
(RUSAGE_CHILDREN), and prints the totals, the floor, and the tests and modules that cost most.

    python benchmarks/suite_cpu.py [--top 25] [-- PYTEST ARGS...]

The per-test figures vary by 10-15 % with this shared host's speed; compare two trees in the same spell.
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import pytest

OUT_ENV = "HCM_SUITE_CPU_DIR"
"""Where each pytest process (the workers, or the one process with ``-n 0``) writes its rows, as JSON."""

_rows = []


def _cpu(who):
    r = resource.getrusage(who)
    return r.ru_utime + r.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """(test id, wall s, CPU s in this process, CPU s of the children reaped meanwhile) for every test."""
    wall, own, children = time.perf_counter(), _cpu(resource.RUSAGE_SELF), _cpu(resource.RUSAGE_CHILDREN)
    yield
    _rows.append((item.nodeid, time.perf_counter() - wall, _cpu(resource.RUSAGE_SELF) - own,
                  _cpu(resource.RUSAGE_CHILDREN) - children))


def pytest_sessionfinish(session):
    folder = os.environ.get(OUT_ENV)
    if folder:
        name = os.environ.get("PYTEST_XDIST_WORKER", "main")
        Path(folder, f"{name}.json").write_text(json.dumps(_rows))


def report(rows, wall, cores, top):
    """The lines this script prints for ``rows`` (as the plugin writes them) of a suite that took ``wall`` s."""
    own = sum(r[2] for r in rows)
    children = sum(r[3] for r in rows)
    total = own + children
    lines = [f"suite: {len(rows)} tests in {wall:.1f} s on {cores} cores; CPU {total:.1f} s ({own:.1f} s in the "
             f"pytest processes, {children:.1f} s in the processes the tests started): at least {total / cores:.1f} s "
             f"however it is packed",
             f"tests by CPU (s: CPU, wall):"]
    for node, w, s, c in sorted(rows, key=lambda r: -(r[2] + r[3]))[:top]:
        lines.append(f"  {s + c:6.1f} {w:6.1f}  {node}")
    modules = defaultdict(lambda: [0.0, 0.0, 0])
    for node, w, s, c in rows:
        m = modules[node.split("::")[0]]
        m[0], m[1], m[2] = m[0] + s + c, m[1] + w, m[2] + 1
    lines.append("modules by CPU (s: CPU, wall, tests):")
    for name, (cpu, w, n) in sorted(modules.items(), key=lambda kv: -kv[1][0])[:top]:
        lines.append(f"  {cpu:6.1f} {w:6.1f} {n:4d}  {name}")
    return lines


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--top", type=int, default=25, help="tests and modules listed (default 25)")
    ap.add_argument("pytest_args", nargs="*", help="passed to pytest after --")
    args = ap.parse_args()
    from orphans import adopt_orphans, reap_orphans      # beside this script

    root = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as folder:
        env = {**os.environ, OUT_ENV: folder,
               "PYTHONPATH": os.pathsep.join(filter(None, [str(Path(__file__).parent), os.environ.get("PYTHONPATH")]))}
        adopt_orphans()
        everything = _cpu(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "suite_cpu",
                               *args.pytest_args], cwd=root, env=env)
        wall = time.perf_counter() - start
        reap_orphans()
        everything = _cpu(resource.RUSAGE_CHILDREN) - everything
        rows = [row for f in Path(folder).glob("*.json") for row in json.loads(f.read_text())]
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print("\n".join(report(rows, wall, cores, args.top)))
    beyond = everything - sum(r[2] + r[3] for r in rows)
    print(f"every process the suite ran: CPU {everything:.1f} s; beyond the tests' rows, {beyond:.1f} s: "
          f"pytest's start-up and collection, and processes orphaned on the way (the sweeps' forkserver workers, "
          f"benchmarks/orphans.py), which no test's row counts")
    return done.returncode


if __name__ == "__main__":
    sys.exit(main())
