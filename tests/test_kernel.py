"""The compiled plant kernels against their plain-Python reference, and the kernel cache's key."""

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from plant_models import jit
from tests.plant_helpers import demo_trace

ROOT = Path(__file__).resolve().parents[1]

PYTHON_RUN = """
import json, sys
import numpy as np
from plant_models import jit
from tests.plant_helpers import demo_trace
assert jit.KERNEL == "python", jit.KERNEL
states, outputs, events, stats = demo_trace(sys.argv[1])
np.save(sys.argv[2], np.hstack([states, outputs]))
print(json.dumps({"events": events, "stats": stats}))
"""


@pytest.mark.skipif(jit.KERNEL != "compiled", reason="numba is not installed: only the Python path exists")
@pytest.mark.parametrize("method", ["esdirk3", "sdirk2"])
def test_compiled_kernels_equal_the_python_reference(method, tmp_path):
    # The demo's whole schedule (fill, snap with its pad contact, vent, hold) on both paths: every state and every
    # output at every communication point agree to 1e-12 of the signal's own scale, the same events are found at the
    # same times, and the step controller took the same decisions (its statistics are equal).
    path = tmp_path / "python.npy"
    env = dict(os.environ, HCM_KERNEL="python", PYTHONPATH=str(ROOT))
    done = subprocess.run([sys.executable, "-c", PYTHON_RUN, method, str(path)], capture_output=True, text=True,
                          env=env, cwd=str(ROOT), timeout=600)
    assert done.returncode == 0, done.stderr
    reference = np.load(path)
    py = json.loads(done.stdout)
    states, outputs, events, stats = demo_trace(method)
    compiled = np.hstack([states, outputs])
    assert compiled.shape == reference.shape
    scale = np.maximum(np.max(np.abs(reference), axis=0), 1e-30)
    worst = np.max(np.abs(compiled - reference) / scale)
    assert worst <= 1e-12, f"compiled and Python kernels differ by {worst:.3g} of a signal's scale"
    assert stats == py["stats"]
    assert len(events) == len(py["events"]) > 0
    for (t, kind, d), (t_py, kind_py, d_py) in zip(events, py["events"]):
        assert (kind, d) == (kind_py, d_py) and abs(t - t_py) <= 1e-12


def test_the_cache_key_covers_every_kernel_source_and_nothing_else(tmp_path, monkeypatch):
    # numba keys a kernel's cache on its own file; a kernel whose callee (another file) changed would load its stale
    # copy. The digest that names the cache directory changes with any kernel source, not with other files.
    copy = tmp_path / "plant_models"
    copy.mkdir()
    for f in Path(jit.__file__).parent.glob("*.py"):
        (copy / f.name).write_bytes(f.read_bytes())
    monkeypatch.setattr(jit, "_PACKAGE_DIR", str(copy))
    monkeypatch.setenv("HCM_CACHE_DIR", str(tmp_path / "cache"))    # where the digest is kept for the next process
    base = jit.kernel_sources_digest()
    callee = copy / "valve.py"                      # valve's kernels are inlined into the stepper's
    text = callee.read_text()
    callee.write_text(text + "\n# an edit\n")
    assert "@kernel" in text and jit.kernel_sources_digest() != base
    callee.write_text(text)
    assert jit.kernel_sources_digest() == base
    plain = copy / "signals.py"
    assert "@kernel" not in plain.read_text()
    plain.write_text(plain.read_text() + "\n# an edit\n")
    assert jit.kernel_sources_digest() == base
    # kept by the native route's first use (asking for the digest writes nothing), a process that comes later
    # (nothing in memory) reads it for these sources, and hashes them again once a file's time stamp differs
    assert not (tmp_path / "cache").exists()
    jit._keep_digest()
    hashed = []
    real = jit._hash_sources
    monkeypatch.setattr(jit, "_hash_sources", lambda names: hashed.append(1) or real(names))
    monkeypatch.setattr(jit, "_SOURCES", {})
    assert jit.kernel_sources_digest() == base and hashed == []
    monkeypatch.setattr(jit, "_SOURCES", {})
    stat = callee.stat()
    os.utime(callee, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1))         # the same bytes, a new time stamp
    assert jit.kernel_sources_digest() == base and hashed == [1]


def test_the_kept_digests_stay_few_whatever_number_of_folders_comes(tmp_path, monkeypatch):
    # the FMU's sources come unzipped in many folders (one per FMU file in the bench's cache, a new one at every
    # instantiation by an importer such as fmpy's extract): the record keeps the most recent
    # KEEP_DIGESTS folders, not one more per run
    monkeypatch.setenv("HCM_CACHE_DIR", str(tmp_path))
    for k in range(jit.KEEP_DIGESTS + 5):
        monkeypatch.setattr(jit, "_SOURCES", {"digest": f"{k:020x}", "folder": f"/tmp/unzip{k}",
                                              "stamp": [["a.py", k, k]], "kept": False})
        jit._keep_digest()
    kept = json.loads((tmp_path / "source-digests.json").read_text())["entries"]
    assert [e["folder"] for e in kept] == [f"/tmp/unzip{k}" for k in range(jit.KEEP_DIGESTS + 4, 4, -1)]


@pytest.mark.skipif(jit.KERNEL != "compiled", reason="numba is not installed")
def test_compiled_kernels_are_cached_under_the_digest():
    from plant_models import stepper

    digest = jit.kernel_sources_digest()
    stepper.write_outputs.py_func                   # a compiled kernel keeps its Python function
    locator = stepper.write_outputs.dispatcher._cache._impl.locator
    assert locator.get_cache_path().startswith(jit.cache_dir())
    assert locator.get_cache_path().endswith(f"stepper-{digest}") and locator.get_source_stamp() == digest
    assert jit.native_dir().startswith(jit.cache_root()) and jit.native_dir().endswith(digest)


@pytest.mark.skipif(jit.KERNEL != "compiled", reason="numba is not installed: nothing is compiled")
def test_a_cold_cache_is_announced_once_it_is_warm_not(tmp_path, monkeypatch, capsys):
    from cosim.progress import notice_compilation

    monkeypatch.setenv("HCM_CACHE_DIR", str(tmp_path))
    notice_compilation()
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "compiling the plant's kernels" in err and str(tmp_path) in err
    folder = Path(jit.native_dir())
    folder.mkdir(parents=True)
    (folder / "stepper.plant_steps-0123.kernel.12.0.tmp").write_bytes(b"")
    (folder / "machine-0123.json").write_text("{}")
    notice_compilation()                         # a record being written, a host's machine record: still cold
    assert "compiling" in capsys.readouterr().err
    (folder / "stepper.plant_steps-0123.kernel").write_text("{}")
    notice_compilation()
    assert capsys.readouterr().err == ""


def test_defining_the_kernels_neither_compiles_nor_imports_numba(tmp_path):
    # defining a kernel makes nothing: numba is imported on the first compile, not at import, so a run whose
    # kernels are compiled already never imports it
    code = ("import sys, plant_models.gripper; from plant_models import jit; "
            "print(jit.cache_is_warm(), 'numba' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=str(ROOT), timeout=120,
                          env=dict(os.environ, HCM_CACHE_DIR=str(tmp_path), PYTHONPATH=str(ROOT)))
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == [str(jit.KERNEL != "compiled"), "False"]
    assert list(tmp_path.iterdir()) == []


def test_a_plant_run_imports_neither_numba_scipy_linalg_nor_matplotlib():
    # A scene builds and imports only what it uses: the compiled plant, once compiled, needs numpy (and llvmlite
    # where the bench's own ELF loader does not apply), not numba (plant_models/native.py), scipy.linalg or
    # scipy.integrate (the scipy method only), and the run without a plot never imports matplotlib. The first run
    # compiles the kernels if this machine has not yet.
    from plant_models import native

    unused = ("numba", "scipy.linalg", "scipy.integrate", "matplotlib")
    unused += ("llvmlite.binding",) if jit.ROUTE == "native" and native.loader() == "elf" else ()
    code = ("import sys\n"
            "from cosim.commands.run import main\n"
            "from cosim.cli import build_parser\n"
            "args = build_parser('run').parse_args(['run', sys.argv[1], '--out', sys.argv[2], '--no-plot',"
            " '--no-progress'])\n"
            "assert main(args) == 0\n"
            f"print('imported:', *(m for m in {unused!r} if m in sys.modules))\n")
    with tempfile.TemporaryDirectory() as tmp:
        for run in ("first", "second"):
            done = subprocess.run([sys.executable, "-c", code, str(ROOT / "scenes" / "pneumatic_snap.toml"),
                                   str(Path(tmp) / run)], capture_output=True, text=True, cwd=str(ROOT),
                                  env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=600)
            assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "imported:"


def test_hcm_runs_start_up_says_a_cold_cache_before_it_loads_the_kernels(monkeypatch, capsys):
    # `hcm run` loads (on a machine's first run: compiles) the kernels in its start-up (cosim.run.load_code): the
    # line that says a minute of compiling is coming is printed before that, and not with --no-progress
    from cosim import run
    from cosim.scene import load_scene
    from plant_models.gripper import GripperPlant

    said = []
    monkeypatch.setattr(jit, "cache_is_warm", lambda: False)
    monkeypatch.setattr(GripperPlant, "load_code", lambda self, **kw: said.append(capsys.readouterr().err))
    scene = load_scene(Path(__file__).resolve().parents[1] / "scenes" / "pneumatic_snap.toml")
    run.load_code(scene)
    run.load_code(scene, progress=False)
    assert len(said) == 2 and "compiling the plant's kernels" in said[0] and said[1] == ""
