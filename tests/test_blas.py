"""The `hcm` process's BLAS (cosim/blas.py): one thread unless the user's environment says otherwise; untouched for a
caller that imports the bench."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from cosim import blas

ROOT = Path(__file__).resolve().parents[1]

# As the program (cli.main() reads sys.argv), a verb that imports nothing heavy; then numpy, and the threads the
# process has once numpy's BLAS has loaded.
PROGRAM = """
import json, os, sys
from cosim import cli
sys.argv = ["hcm", "run", "--help"]
try:
    cli.main()
except SystemExit:
    pass
import numpy
print(json.dumps({name: os.environ.get(name) for name in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
                 | {"threads": len(os.listdir("/proc/self/task"))}))
"""


def _program(environ):
    done = subprocess.run([sys.executable, "-c", PROGRAM], capture_output=True, text=True, timeout=120, cwd=ROOT,
                          env=environ)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.splitlines()[-1])


def _without_blas_settings():
    return {k: v for k, v in os.environ.items() if k not in blas.THREAD_VARIABLES}


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="counts threads in /proc")
def test_the_program_loads_numpy_with_one_blas_thread():
    seen = _program(_without_blas_settings())
    assert seen == {"OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "threads": 1}


def test_the_users_own_setting_wins():
    seen = _program(_without_blas_settings() | {"OPENBLAS_NUM_THREADS": "2"})
    assert seen["OPENBLAS_NUM_THREADS"] == "2" and seen["MKL_NUM_THREADS"] == "1"


def test_single_threaded_sets_only_what_the_environment_lacks():
    environ = {"MKL_NUM_THREADS": "4"}
    assert blas.single_threaded(environ) == ["OPENBLAS_NUM_THREADS"]
    assert environ == {"MKL_NUM_THREADS": "4", "OPENBLAS_NUM_THREADS": "1"}


def test_a_caller_that_imports_the_bench_keeps_its_environment():
    code = ("import json, os; from cosim import cli, run; "
            "print(json.dumps([os.environ.get(n) for n in ('OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS')]))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT,
                          env=_without_blas_settings())
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == [None, None]
