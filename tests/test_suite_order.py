"""The suite's own set-up (tests/conftest.py)."""

from pathlib import Path

from tests.conftest import LONGEST_FIRST

ROOT = Path(__file__).resolve().parents[1]


def test_the_longest_first_modules_exist():
    # conftest hands these modules to the workers first; one renamed without the list would silently fall back to
    # its place in the collection (the two workers then finish apart again): the list is kept true here instead
    assert [path for path in LONGEST_FIRST if not (ROOT / path).is_file()] == []
    assert len(set(LONGEST_FIRST)) == len(LONGEST_FIRST)


def test_the_suite_cpu_report_adds_the_tests_and_their_children_and_divides_by_the_cores():
    from benchmarks.suite_cpu import report

    rows = [("tests/a.py::x", 1.0, 0.5, 2.0), ("tests/a.py::y", 3.0, 0.1, 0.0), ("hil_tests/b.py::z", 2.0, 1.0, 4.0)]
    lines = report(rows, wall=4.0, cores=2, top=2)
    assert lines[0].startswith("suite: 3 tests in 4.0 s on 2 cores; CPU 7.6 s (1.6 s in the pytest processes, 6.0 s")
    assert lines[0].endswith("at least 3.8 s however it is packed")
    assert [line.split()[-1] for line in lines[2:4]] == ["hil_tests/b.py::z", "tests/a.py::x"]    # by CPU, top 2
    assert lines[-2].split() == ["5.0", "2.0", "1", "hil_tests/b.py"] and lines[-1].split()[-1] == "tests/a.py"
