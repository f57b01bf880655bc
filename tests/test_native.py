"""The native route (plant_models/native.py): numba's machine code loaded by llvmlite, against numba's own route and
the Python functions, for the calls it takes and the ones it hands to numba."""

import os
import pickle
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from plant_models import elf, jit, stepper, valve
from plant_models import native as native_module

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(jit.ROUTE != "native", reason="the native route runs only with numba installed")

TRACE = """
import sys
import numpy as np
from plant_models import jit
from tests.plant_helpers import demo_trace
assert jit.ROUTE == sys.argv[1], jit.ROUTE
states, outputs, events, stats = demo_trace("esdirk3")
np.save(sys.argv[2], np.hstack([states, outputs]))
loaders = sorted({name for lib in jit._LIBRARIES.values() for name in lib.loaded_by})
print(",".join(loaders) or "-", 'llvmlite.binding' in sys.modules, 'numba' in sys.modules)
"""


def _trace(route, path, loader="elf"):
    """(states and outputs of the demo, the loaders of its objects, llvmlite imported, numba imported)."""
    env = dict(os.environ, HCM_KERNEL={"native": "compiled"}.get(route, route), PYTHONPATH=str(ROOT),
               HCM_NATIVE_LOADER=loader)
    done = subprocess.run([sys.executable, "-c", TRACE, route, str(path)], capture_output=True, text=True,
                          env=env, cwd=str(ROOT), timeout=900)
    assert done.returncode == 0, done.stderr
    loaders, llvmlite, numba = done.stdout.split()[-3:]
    return np.load(path), loaders, llvmlite == "True", numba == "True"


def test_the_native_route_runs_numbas_code_bit_for_bit(tmp_path):
    # the same machine code, called through a C wrapper instead of numba's dispatcher, and loaded by the bench's
    # ELF loader or by llvmlite's MCJIT: the demo's every state and output at every communication point are
    # identical; a process whose kernels are compiled never imports numba, and with the ELF loader not llvmlite
    by_numba, *_ = _trace("numba", tmp_path / "numba.npy")
    _trace("native", tmp_path / "warm.npy")                  # compiles on a cold cache
    by_mcjit, loaders, llvmlite, numba = _trace("native", tmp_path / "mcjit.npy", loader="llvmlite")
    assert (loaders, llvmlite, numba) == ("llvmlite", True, False)
    native, loaders, llvmlite, numba = _trace("native", tmp_path / "native.npy")
    assert np.array_equal(by_mcjit, by_numba)
    assert np.array_equal(native, by_numba)
    if native_module.loader() == "elf":
        assert (loaders, llvmlite, numba) == ("elf", False, False)


def _history():
    times = np.array([0.0, 0.1, 0.2, 0.35])
    values = np.array([0.0, 1.0, 0.5, 0.0])
    return times, values


def test_a_call_the_wrapper_does_not_take_goes_to_numba_with_the_same_answer():
    times, values = _history()
    strided = np.repeat(times, 2)[::2]                       # a view with a stride: numba's dispatcher takes it
    assert not strided.flags.c_contiguous
    frozen = times.copy()                                    # read-only: numba types it so, the wrapper does not
    frozen.flags.writeable = False
    for t in (0.05, 0.1, 0.3, 1.0):
        expected = valve.command_at.py_func(times, values, 4, t)
        assert valve.command_at(times, values, 4, t) == expected
        assert valve.command_at(strided, values, 4, t) == expected
        assert valve.command_at(frozen, values, 4, t) == expected


def test_each_signature_gets_its_own_entry():
    # an int where a float was: numba types it int64 and compiles another specialisation; so does the native route
    times, values = _history()
    assert valve.command_at(times, values, 4, 0.2) == 0.5
    assert valve.command_at(times, values, 4, 1) == 0.0
    assert valve.command_at(times, values, np.int64(2), 0.2) == 1.0
    codes = set(valve.command_at._entries)
    assert ("float64:1", "float64:1", "i", "f") in codes and ("float64:1", "float64:1", "i", "i") in codes


def test_a_bound_call_has_its_entry_loaded_before_it_runs_in_another_thread():
    # Kernel.bind finds (and loads) the compiled entry in the caller's thread, so the thread that runs it later only
    # passes the arguments: the error twin does this beside the master (cosim/error_estimate.py)
    times, values = _history()
    codes = ("float64:1", "float64:1", "i", "f")
    valve.command_at._entries.pop(codes, None)                # as if no call had loaded it yet (a cache)
    valve.command_at._last = None
    bound = valve.command_at.bind(times, values, 4, 0.3)
    assert valve.command_at._entries.get(codes) is not None
    got = []
    worker = threading.Thread(target=lambda: got.append(bound()))
    worker.start()
    worker.join()
    assert got == [valve.command_at.py_func(times, values, 4, 0.3)]
    assert jit.bind(valve.command_at.py_func, times, values, 4, 0.3)() == got[0]     # the reference path's bind


def test_threads_calling_one_kernel_keep_their_own_arguments_and_results():
    # ctypes releases the GIL during the call, so each thread has its own argument and result buffers
    times, values = _history()
    grid = np.linspace(-0.1, 0.5, 997)
    expected = [valve.command_at.py_func(times, values, 4, float(t)) for t in grid]
    wrong = []

    def work(offset):
        mine = times + 0.0                                   # each thread its own array objects too
        for k in range(3000):
            i = (k * 7 + offset) % grid.size
            got = valve.command_at(mine if k % 2 else times, values, 4, float(grid[i]))
            if got != expected[i]:
                wrong.append((offset, i, got))

    threads = [threading.Thread(target=work, args=(n,)) for n in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert wrong == []


def test_a_kernel_pickles_as_a_reference():
    assert pickle.loads(pickle.dumps(stepper.plant_step)) is stepper.plant_step


LOAD = """
import numpy as np
from plant_models import jit, valve
print(valve.command_at(np.array([0.0, 1.0]), np.array([2.0, 3.0]), 2, 1.5))
"""


def test_a_damaged_record_is_compiled_again(tmp_path):
    # a record that does not parse (a disk that filled up, an edit by hand) is not trusted: the kernel is compiled
    # again and its record rewritten
    env = dict(os.environ, HCM_CACHE_DIR=str(tmp_path), PYTHONPATH=str(ROOT))

    def run():
        done = subprocess.run([sys.executable, "-c", LOAD], capture_output=True, text=True, env=env, cwd=str(ROOT),
                              timeout=600)
        assert done.returncode == 0, done.stderr
        return done.stdout.split()

    old = [tmp_path / "native" / f"{k:020x}" for k in range(jit.KEEP_VERSIONS + 1)]   # other code versions' folders
    for k, path in enumerate(old):
        path.mkdir(parents=True)
        os.utime(path, (1e9 + k, 1e9 + k))
    assert run() == ["3.0"]
    # the cold start (this code's first compile) kept the KEEP_VERSIONS - 1 most recently used other versions
    assert [p.exists() for p in old] == [False, False] + [True] * (jit.KEEP_VERSIONS - 1)
    folder = Path(env["HCM_CACHE_DIR"]) / "native" / jit.kernel_sources_digest()
    record, = folder.glob("valve.command_at-*.kernel")
    assert native_module.read_kernel_record(record)["returns"] == ["f"]
    whole = record.read_bytes()
    for damaged in (b'{"kernel": "valve.comm', whole[:len(whole) // 2], whole.replace(b'"returns"', b'"returnz"')):
        record.write_bytes(damaged)
        assert native_module.read_kernel_record(record) is None
        assert run() == ["3.0"]
        assert native_module.read_kernel_record(record)["returns"] == ["f"]


BROKEN = """
import warnings
import numpy as np
from plant_models import jit, native, valve

def broken(name):
    raise ImportError(f"no {name} here")

native._extension = broken                   # as on a platform whose numba keeps its C helpers elsewhere
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    got = [valve.command_at(np.array([0.0, 1.0]), np.array([2.0, 3.0]), 2, t) for t in (0.5, 1.5)]
print(got, len([w for w in caught if "cannot be loaded without numba" in str(w.message)]))
"""


def test_a_platform_where_the_native_route_cannot_load_runs_numbas_route_and_says_so_once(tmp_path):
    env = dict(os.environ, HCM_CACHE_DIR=str(tmp_path), PYTHONPATH=str(ROOT))
    done = subprocess.run([sys.executable, "-c", BROKEN], capture_output=True, text=True, env=env, cwd=str(ROOT),
                          timeout=600)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["[2.0,", "3.0]", "1"]


NO_NUMBA = """
import sys, warnings
import numpy as np
from plant_models import jit, valve
assert jit.KERNEL == "compiled"
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    got = [float(valve.command_at(np.array([0.0, 1.0]), np.array([2.0, 3.0]), 2, t)) for t in (0.5, 1.5)]
print(got, len([w for w in caught if "numba does not import" in str(w.message)]))
"""


def test_a_numba_that_does_not_import_leaves_the_uncompiled_kernels_in_python(tmp_path):
    # nothing compiled in this cache and no numba to compile with: the Python function answers, and says why once
    fake = tmp_path / "site" / "numba"          # installed but does not import (e.g. against an unsupported numpy)
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('this numba is broken')\n")
    env = dict(os.environ, HCM_CACHE_DIR=str(tmp_path / "cache"), PYTHONPATH=f"{tmp_path / 'site'}:{ROOT}")
    done = subprocess.run([sys.executable, "-c", NO_NUMBA], capture_output=True, text=True, env=env, cwd=str(ROOT),
                          timeout=600)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["[2.0,", "3.0]", "1"]


def test_the_cache_keeps_the_most_recently_used_code_versions_only(tmp_path):
    """prune_versions: this version and the KEEP_VERSIONS - 1 most recently used others stay (native and numba
    folders of one digest count together); of the others only the files the cache writes go, and a folder once it
    is empty; nothing that is not one of the cache's own digest folders is touched."""
    def version(digest, age_s, modules=("stepper", "dirk")):
        native = tmp_path / "native" / digest
        native.mkdir(parents=True)
        (native / f"stepper.plant_step-{'1' * 20}.kernel").write_text("{}")
        (native / f"stepper.plant_step-{'1' * 20}.kernel.123.456.tmp").write_text("{")    # an interrupted write
        (native / f"stepper.plant_step-{'2' * 20}.json").write_text("{}")               # an older code's record
        paths = [native]
        for m in modules:
            folder = tmp_path / "numba" / f"{m}-{digest}"
            folder.mkdir(parents=True)
            (folder / f"{m}.plant_step-103.py311.nbi").write_bytes(b"index")
            (folder / f"{m}.plant_step-103.py311.1.nbc").write_bytes(b"code")
            paths.append(folder)
        for p in paths:
            os.utime(p, (1e9 - age_s, 1e9 - age_s))
        return paths

    digests = [f"{k:020x}" for k in range(7)]
    made = {d: version(d, age_s=100 * k) for k, d in enumerate(digests)}   # digests[0] used last
    os.utime(made[digests[6]][1], (1e9 + 50, 1e9 + 50))     # an old version whose numba folder was used lately
    current = "f" * 20
    made[current] = version(current, age_s=10_000)           # this code: kept whatever its age
    mine = [tmp_path / "notes.txt", tmp_path / "native" / "not-a-digest", tmp_path / "numba" / ("a" * 20)]
    mine[0].write_text("mine")
    mine[1].mkdir()
    mine[2].mkdir()                                         # a digest name without a module: not numba's
    foreign = made[digests[5]][1] / "my_notes.txt"          # a user's file in a version's folder
    foreign.write_text("mine")
    os.utime(foreign.parent, (1e9 - 500, 1e9 - 500))        # as old as its version
    removed = jit.prune_versions(str(tmp_path), current, keep=4)
    assert sorted(removed) == sorted(digests[2:6])
    kept = [current, digests[6], digests[0], digests[1]]
    assert all(p.is_dir() and len(list(p.iterdir())) == (3 if p.parent.name == "native" else 2) for d in kept for p in made[d])
    assert not any(p.exists() for d in removed for p in made[d] if p != foreign.parent)
    assert [p.name for p in foreign.parent.iterdir()] == ["my_notes.txt"]   # only the cache's own files went
    assert all(p.exists() for p in mine)
    assert jit.prune_versions(str(tmp_path / "nothing-here"), current) == []
