"""What each part may import (docs/architecture.md), checked twice: in the source, and in a fresh interpreter.

* ``plant_models`` (physics) imports nothing of cosim, controller or firmware_py;
* ``controller`` (the bench controller and tuning, shipped against real hardware) nothing of cosim or firmware_py:
  it reaches the simulated rig through python-can's ``hcmsim`` interface, by configuration;
* the FMU package ``cosim/fmu/`` only plant_models (an FMU carries the plant and nothing else);
* ``firmware_py`` only what MicroPython has: tests/test_firmware_imports.py checks that, under MicroPython itself.

The source check reads every import statement (function-level and relative ones included); the runtime check imports
every module of a part in a subprocess and lists what got loaded, which also catches imports by name
(``importlib.import_module``) and imports made by what a part imports.
"""

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROJECT = ("plant_models", "controller", "firmware_py", "cosim")

ALLOWED = {
    "plant_models": ("plant_models",),
    "controller": ("controller", "plant_models"),
    "cosim/fmu": ("cosim.fmu", "plant_models"),
}
"""Part (a folder) -> the project modules its code may import: these packages and what is inside them."""


def _module_name(path):
    return ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")


def imported_modules(path):
    """``(absolute module name, line)`` of every import in the file at ``path``, relative imports resolved."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = _module_name(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            module = ".".join(base + ([node.module] if node.module else []))
            names = [module] if node.module else [".".join(base + [alias.name]) for alias in node.names]
            for name in names:
                yield name, node.lineno


def allowed(name, part):
    """True if module ``name`` is outside the project, or inside what ``part`` may import."""
    if name.split(".")[0] not in PROJECT:
        return True
    return any(name == ok or name.startswith(ok + ".") for ok in ALLOWED[part])


def part_files(part):
    folder = ROOT / part
    if not folder.is_dir():
        pytest.skip(f"{part}/ does not exist in this checkout yet")
    return sorted(folder.rglob("*.py"))


@pytest.mark.parametrize("part", sorted(ALLOWED))
def test_source_imports_only_what_the_part_may(part):
    bad = [f"{p.relative_to(ROOT)}:{line} imports {name}"
           for p in part_files(part) for name, line in imported_modules(p) if not allowed(name, part)]
    assert not bad, "\n".join(bad)


def test_the_source_check_sees_function_level_relative_and_package_imports(tmp_path, monkeypatch):
    # the check itself, on a file that breaks each rule once
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    (tmp_path / "controller").mkdir()
    bad = tmp_path / "controller" / "x.py"
    bad.write_text("import can\nfrom . import frames\n\ndef f():\n    from cosim.rig import SimulatedRig\n"
                   "    import firmware_py.app\n")
    found = [(name, line) for name, line in imported_modules(bad) if not allowed(name, "controller")]
    assert found == [("cosim.rig", 5), ("firmware_py.app", 6)]
    (tmp_path / "cosim" / "fmu").mkdir(parents=True)
    fmu = tmp_path / "cosim" / "fmu" / "__init__.py"
    fmu.write_text("from . import slave\nfrom .. import master\nfrom ..errors import ConfigError\n"
                   "import plant_models.gripper\n")
    found = [(name, line) for name, line in imported_modules(fmu) if not allowed(name, "cosim/fmu")]
    assert found == [("cosim.master", 2), ("cosim.errors", 3)]


def loaded_after_importing(modules, code=""):
    """The project modules loaded in a fresh interpreter after importing ``modules`` (and running ``code``)."""
    script = (f"import importlib, json, sys\nfor m in {list(modules)!r}:\n    importlib.import_module(m)\n{code}\n"
              f"print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in {PROJECT!r})))")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.splitlines()[-1])


@pytest.mark.parametrize("part", sorted(ALLOWED))
def test_importing_every_module_of_a_part_loads_only_what_it_may(part):
    modules = [_module_name(p) for p in part_files(part)]
    parents = {"cosim"} if part.startswith("cosim/") else set()  # importing cosim.fmu runs cosim/__init__.py
    stray = [m for m in loaded_after_importing(modules) if not allowed(m, part) and m not in parents]
    assert not stray, stray


def test_a_hardware_bench_session_loads_no_simulation():
    # `hcm bench` on a real interface (python-can's virtual one here): the CLI's own modules (cli; timing, the
    # stdlib-only clock it imports first; blas and collector, its stdlib-only BLAS and garbage collector set-up) and
    # the error classes, nothing of the rig, the simulated bus, the plant or the firmware
    code = ("from cosim.cli import main\nimport uuid\n"
            "rc = main(['bench', '--interface', 'virtual', '--channel', str(uuid.uuid4()), '--no-log', 'status', "
            "'--timeout', '0.05'])\nassert rc == 5, rc")
    loaded = loaded_after_importing([], code)
    outside = [m for m in loaded if not m.startswith("controller.") and m != "controller"]
    assert outside == ["cosim", "cosim.blas", "cosim.cli", "cosim.collector", "cosim.errors", "cosim.timing",
                       "plant_models", "plant_models.errors"], outside


def test_the_rig_is_built_by_the_interface_not_by_the_controller():
    # the controller opens can.Bus(interface="hcmsim", rig="gripper") and runs a command; cosim.rig is loaded, but
    # by python-can's interface entry point (cosim.simbus), and the controller's modules still import none of it
    code = ("import can\nfrom controller.bench import BenchController\n"
            "bus = can.Bus(interface='hcmsim', channel='layering', rig='gripper')\n"
            "assert BenchController(bus).status().state == 'OPEN'\nbus.shutdown()")
    loaded = loaded_after_importing(["controller.bench"], code)
    assert "cosim.rig" in loaded and "firmware_py.app" in loaded
