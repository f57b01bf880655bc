"""The ELF loader (plant_models/elf.py): numba's object files placed without LLVM, the same code as MCJIT runs, and
everything it does not do handed to llvmlite."""

import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from plant_models import elf, jit, native, valve

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(jit.ROUTE != "native" or native.loader() != "elf",
                                reason="the ELF loader runs on x86-64 Linux with numba installed")

CODES = ("float64:1", "float64:1", "i", "f")
TIMES, VALUES = np.array([0.0, 0.1, 0.2, 0.35]), np.array([0.0, 1.0, 0.5, 0.0])


def _record():
    """The record of valve.command_at at CODES in this code's cache (compiled first if it is not there)."""
    valve.command_at(TIMES, VALUES, 4, 0.2)
    library = jit._library()
    machine = native._machine_of_host(library.folder)
    return native.read_kernel_record(native.kernel_record_path(library.folder, valve.command_at.qualified_name, CODES,
                                                               machine))


def _call(address):
    entry = native.Entry(address, CODES, ("f",), False)
    return [entry((TIMES, VALUES, 4, t)) for t in (-0.1, 0.05, 0.1, 0.27, 1.0)]


def _mapping(address):
    """The permissions ('r-xp', ...) of the mapping of this process that holds ``address``."""
    with open("/proc/self/maps") as f:
        for line in f:
            span, perms = line.split()[:2]
            lo, hi = (int(x, 16) for x in span.split("-"))
            if lo <= address < hi:
                return perms
    return None


def test_a_loaded_kernel_answers_as_its_python_function_from_memory_never_writable_and_executable():
    record = _record()
    symbols = elf.load(record["object"], native._resolve)
    address = symbols[record["symbol"]]
    expected = [valve.command_at.py_func(TIMES, VALUES, 4, t) for t in (-0.1, 0.05, 0.1, 0.27, 1.0)]
    assert _call(address) == expected
    assert _mapping(address) == "r-xp"


def _patched(obj, at, fmt, value):
    data = bytearray(obj)
    struct.pack_into(fmt, data, at, value)
    return bytes(data)


def _first_relocation(obj):
    """The file offset of the first RELA entry against a loaded section."""
    sections = elf._sections(obj)
    rela = next(s for s in sections if s.type == elf.SHT_RELA and elf._is_loaded(sections[s.info]))
    return rela.offset


def test_what_the_loader_does_not_do_is_refused_not_guessed():
    obj = _record()["object"]
    machine_at, info_at = 18, _first_relocation(obj) + 8        # e_machine; the first RELA entry's r_info
    info = struct.unpack_from("<Q", obj, info_at)[0]
    cases = {
        "not an ELF file": b"MZ" + obj[2:],
        "not a 64-bit little-endian x86-64 relocatable object": _patched(obj, machine_at, "<H", 183),   # aarch64
        "relocation type 9": _patched(obj, info_at, "<Q", (info >> 32 << 32) | 9),                      # GOTPCREL
        "a damaged object": obj[:len(obj) // 2],                                                          # cut short
    }
    for message, damaged in cases.items():
        with pytest.raises(elf.Unsupported, match=message):
            elf.load(damaged, native._resolve)
    with pytest.raises(elf.Unsupported, match="undefined symbol"):
        elf.load(obj, lambda name: None)


def test_an_object_refused_after_its_memory_was_allocated_gives_the_memory_back(monkeypatch):
    # An unknown relocation type and an undefined symbol are found after the two mappings were made: each is unmapped
    # again (munmap answers 0 for exactly those addresses and sizes), and nothing else is.
    obj = _record()["object"]
    info_at = _first_relocation(obj) + 8
    info = struct.unpack_from("<Q", obj, info_at)[0]
    allocated, released = [], []                # (address, size); ((address, size), munmap's status)
    allocate, release = elf._allocate, elf._release

    def recording_allocate(size):
        allocated.append((allocate(size), size))
        return allocated[-1][0]

    def recording_release(address, size):
        status = release(address, size)
        released.append(((address, size), status))
        return status

    monkeypatch.setattr(elf, "_allocate", recording_allocate)
    monkeypatch.setattr(elf, "_release", recording_release)
    for damaged, resolve in ((_patched(obj, info_at, "<Q", (info >> 32 << 32) | 9), native._resolve),
                             (obj, lambda name: None)):
        allocated.clear()
        released.clear()
        with pytest.raises(elf.Unsupported):
            elf.load(damaged, resolve)
        assert len(allocated) == 2 and released == [(a, 0) for a in allocated]
    allocated.clear()
    released.clear()
    symbols = elf.load(obj, native._resolve)                 # a loaded object keeps its memory
    assert len(allocated) == 2 and released == [] and _mapping(symbols[_record()["symbol"]]) == "r-xp"


def test_an_object_the_loader_refuses_is_loaded_by_llvmlite_with_the_same_answers(monkeypatch):
    def refuse(obj, resolve, wanted=None):
        raise elf.Unsupported("as if it used a relocation the loader does not know")

    library = native.Library(jit._library().folder)
    times = (-0.1, 0.05, 0.1, 0.27, 1.0)
    expected = [library.entry(valve.command_at, CODES)((TIMES, VALUES, 4, t)) for t in times]
    monkeypatch.setattr(elf, "load", refuse)
    got = [library.entry(valve.command_at, CODES)((TIMES, VALUES, 4, t)) for t in times]
    assert library.loaded_by == ["elf"] * len(times) + ["llvmlite"] * len(times)
    assert got == expected


def test_the_loader_is_chosen_by_HCM_NATIVE_LOADER_and_a_wrong_name_is_refused(monkeypatch):
    monkeypatch.setenv("HCM_NATIVE_LOADER", "llvmlite")
    assert native.loader() == "llvmlite"
    monkeypatch.setenv("HCM_NATIVE_LOADER", "ld.so")
    with pytest.raises(ValueError, match="HCM_NATIVE_LOADER = 'ld.so' is not allowed: one of elf, llvmlite"):
        native.loader()


EXIT_DURING_A_KERNEL = """
import sys, time
from dataclasses import replace
from cosim.error_estimate import schedule_twin
from cosim.scene import load_scene
from plant_models import jit

scene = load_scene(sys.argv[1])
twin = schedule_twin(replace(scene, duration=3600.0)).start()   # one kernel call of some seconds, in a daemon thread
time.sleep(0.5)
loaders = sorted({n for lib in jit._LIBRARIES.values() for n in lib.loaded_by})
assert twin._thread.is_alive() and loaders == ["elf"], (twin._thread.is_alive(), loaders)
"""


def test_the_interpreter_exits_cleanly_while_a_daemon_thread_runs_a_loaded_kernel():
    # The hour-long run stopped by Ctrl-C exits while the replay twin's thread is inside its one long kernel call.
    # Code kept in a Python mmap object was unmapped when the interpreter's exit collected it, under that thread:
    # SIGSEGV instead of the run's exit status. The loader's memory is never unmapped.
    done = subprocess.run([sys.executable, "-c", EXIT_DURING_A_KERNEL, str(ROOT / "scenes" / "pneumatic_snap.toml")],
                          capture_output=True, text=True, cwd=str(ROOT), env=dict(os.environ, PYTHONPATH=str(ROOT)),
                          timeout=600)
    assert done.returncode == 0, done.stderr
