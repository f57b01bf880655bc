"""The suite's own set-up (tests/conftest.py)."""

from pathlib import Path

from tests.conftest import LONGEST_FIRST

ROOT = Path(__file__).resolve().parents[1]


def test_the_longest_first_modules_exist():
    # conftest hands these modules to the workers first; one renamed without the list would silently fall back to
    # its place in the collection (the two workers then finish apart again): the list is kept true here instead
    assert [path for path in LONGEST_FIRST if not (ROOT / path).is_file()] == []
    assert len(set(LONGEST_FIRST)) == len(LONGEST_FIRST)
