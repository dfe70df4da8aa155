"""The mutation check's planted bugs (.ci/mutants.py) still fit the code: each line a mutant changes is in
its file exactly once, and each test it names exists, so a refactor that moves one fails here, in `make
test`, rather than at the end of CI."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("ci_mutants", ROOT / ".ci" / "mutants.py")
mutants = sys.modules["ci_mutants"] = importlib.util.module_from_spec(spec)  # (its dataclasses look it up)
spec.loader.exec_module(mutants)


@pytest.mark.parametrize("mutant", mutants.MUTANTS, ids=lambda m: m.name.split(":")[0])
def test_each_mutant_changes_lines_that_are_there_once_and_names_tests_that_exist(mutant):
    for file, old, new in mutant.changes:
        assert (ROOT / file).read_text().count(old) == 1, (file, old)
        assert old != new
    for test in mutant.tests:
        path, _, name = test.partition("::")
        assert (ROOT / path).is_file(), test
        assert not name or f"def {name.split('[')[0]}(" in (ROOT / path).read_text(), test


def test_a_mutant_whose_line_moved_stops_the_check_naming_it(tmp_path):
    (tmp_path / "services").mkdir()
    (tmp_path / "services" / "x.py").write_text("a = 1\n")
    moved = mutants.Mutant("x: gone", (("services/x.py", "a = 2", "a = 3"),), ())
    with pytest.raises(SystemExit, match=r"x: gone.*holds 0 copies"):
        mutants.plant(moved, tmp_path)
