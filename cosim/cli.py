"""The `hcm` command line: one module per verb under `cosim.commands` (or `controller`), registered here explicitly.

Each command module defines ``add_parser(subparsers)`` and ``main(args) -> int``. A :class:`BenchError` becomes one
``error: ...`` line on stderr and its exit status; tracebacks only with ``--debug``.
"""

from cosim import timing  # noqa: F401  (first: its import time bounds the interpreter's start, cosim/timing.py)

import argparse
import importlib
import signal
import sys

from controller.outdir import OutputRefused
from cosim import blas, collector
from cosim.errors import BenchError, NumericalError
from plant_models.errors import ModelConfigError, PlantNumericalError

# verb -> module; imported only when that verb runs, so `hcm run` never imports python-can unless the scene needs it.
COMMANDS = {
    "run": "cosim.commands.run",
    "capacity": "cosim.commands.capacity",
    "accuracy": "cosim.commands.accuracy",
    "stress": "cosim.commands.stress",
    "sweep": "cosim.commands.sweep",
    "fmu": "cosim.commands.fmu",
    "bench": "controller.cli_bench",
    "tune": "cosim.commands.tune",
    "verify": "cosim.commands.verify",
    "rig": "cosim.commands.rig",
}


class Parser(argparse.ArgumentParser):
    """argparse with its usage errors as one ``error:`` line (exit 2), like every other bad input."""

    def error(self, message):
        self.exit(2, f"error: {self.prog}: {message} (see {self.prog} --help)\n")


def build_parser(verb=None):
    parser = Parser(prog="hcm", description="HCM gripper co-simulation bench")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module in COMMANDS.items():
        if verb is None or name == verb:
            importlib.import_module(module).add_parser(sub)
        else:
            sub.add_parser(name)  # listed in --help; its module loads only when chosen
    return parser


def main(argv=None):
    """Run one verb; its exit status. Called without ``argv``, as the `hcm` program, it also sets the process's
    BLAS to one thread (cosim/blas.py) and its garbage collector up for a command (cosim/collector.py), and for
    `hcm run` forks the plot worker before it parses the line. A caller's process, perhaps large, forks it only
    when a run takes it: tests/test_bad_inputs.py's refused lines, in process, spent 1.4-1.5 s of CPU in forked
    workers before, 0.9-1.0 s (its other commands) after."""
    program = argv is None
    if program:
        blas.single_threaded()           # before anything imports numpy (cosim/blas.py)
        collector.program_starts()
        argv = sys.argv[1:]
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _terminate)
    verb = next((a for a in argv if not a.startswith("-")), None)
    early = program and verb == "run" and "--no-plot" not in argv
    if early:
        from cosim import plot_worker
        plot_worker.start_early()        # before the parser and the verb's imports: the plot's imports start sooner
    try:
        return _run(argv, verb)
    finally:
        if early:
            plot_worker.cancel_early()   # a worker no run took (the line did not parse, the run failed early)
        collector.program_ends()


def _run(argv, verb):
    parser = build_parser(verb if verb in COMMANDS else None)
    args = parser.parse_args(argv)
    collector.verb_starts(args.command)
    try:
        return int(args.func(args) or 0)
    except (BenchError, PlantNumericalError, ModelConfigError, OutputRefused) as exc:
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        if isinstance(exc, (BenchError, OutputRefused)):
            return exc.exit_status
        return NumericalError.exit_status if isinstance(exc, PlantNumericalError) else 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130


def _terminate(signum, frame):
    """SIGTERM ends a verb as Ctrl-C does: its output folder's temporary files are removed, nothing is left."""
    raise KeyboardInterrupt


if __name__ == "__main__":
    sys.exit(main())
