"""``hcm`` with some of its module constants set first (tests only): a wall-clock threshold the test would otherwise
wait out, shortened. The code path is the user's; only the constant differs.

    python tests/hcm_with.py MODULE.NAME=VALUE [...] -- HCM_ARGS...

VALUE is a Python literal. The modules are imported before ``cosim.cli``, as ``cosim.cli`` imports them itself; then
``cosim.cli.main()`` runs as the ``hcm`` program does (its arguments from ``sys.argv``: its BLAS and garbage
collector set up for a command), so a module named here must not import numpy (``cosim.timing`` and
``cosim.progress`` do not).
"""

import ast
import importlib
import sys


def command(*constants):
    """The command line that starts ``hcm`` with ``constants`` (``MODULE.NAME=VALUE``) set; append hcm's arguments."""
    return [sys.executable, __file__, *constants, "--"]


def main(argv):
    split = argv.index("--")
    for setting in argv[:split]:
        target, value = setting.split("=", 1)
        module, name = target.rsplit(".", 1)
        owner = importlib.import_module(module)
        if not hasattr(owner, name):
            raise SystemExit(f"hcm_with: {module} has no {name}")
        setattr(owner, name, ast.literal_eval(value))
    if "numpy" in sys.modules:
        raise SystemExit(f"hcm_with: {argv[:split]} imported numpy before hcm could set its BLAS up")
    from cosim.cli import main as hcm
    sys.argv = ["hcm", *argv[split + 1:]]
    return hcm()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
