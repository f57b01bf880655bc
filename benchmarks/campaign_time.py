"""How long the user waits for the HIL campaign: `hcm verify --out DIR` and the `hil` pytest suite, whole commands
(start-up, FMU build, every case, report and plots), run one after the other in this script, against the 5 minute
budget of issue 10. Prints wall and CPU seconds of each and their ratio to the budget.

    python3 benchmarks/campaign_time.py
"""

import subprocess
import sys
import tempfile
import time
from pathlib import Path

from orphans import children_cpu

ROOT = Path(__file__).resolve().parents[1]
BUDGET_S = 300.0


def timed(argv):
    cpu, start = children_cpu(), time.perf_counter()
    done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True)
    return time.perf_counter() - start, children_cpu() - cpu, done


def main():
    with tempfile.TemporaryDirectory() as tmp:
        runs = {
            "hcm verify": [sys.executable, "-m", "cosim.cli", "verify", "--out", str(Path(tmp) / "verify")],
            "pytest -m hil": [sys.executable, "-m", "pytest", "-q", "-m", "hil", "-p", "no:cacheprovider"],
        }
        for label, argv in runs.items():
            wall, cpu, done = timed(argv)
            tail = (done.stdout.strip().splitlines() or [""])[-1]
            print(f"{label:14s} wall {wall:6.1f} s  cpu {cpu:6.1f} s  = {wall / BUDGET_S:.2f} x the {BUDGET_S:.0f} s "
                  f"budget  (exit {done.returncode}: {tail})")


if __name__ == "__main__":
    main()
