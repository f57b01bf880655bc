"""What each part may import (docs/architecture.md): plant_models never reaches up into cosim, controller, firmware."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "plant_models": {"cosim", "controller", "firmware_py"},
    "controller": {"firmware_py"},
}


def imported_packages(path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name.split(".")[0], node.lineno
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module.split(".")[0], node.lineno


@pytest.mark.parametrize("part", sorted(FORBIDDEN))
def test_part_imports_only_what_it_may(part):
    bad = [f"{p.relative_to(ROOT)}:{line} imports {name}"
           for p in sorted((ROOT / part).rglob("*.py"))
           for name, line in imported_packages(p) if name in FORBIDDEN[part]]
    assert not bad, "\n".join(bad)
