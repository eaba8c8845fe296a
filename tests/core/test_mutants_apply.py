"""``make mutants`` stays runnable: each mutant's text is in its module exactly once
(tests/mutants/mutants.py; a refactoring that moves the text must move the mutant too)."""

import pathlib

import pytest

from ..mutants.mutants import MUTANTS

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("mutant", MUTANTS, ids=[m.name for m in MUTANTS])
def test_mutant_text_occurs_once(mutant):
    source = (ROOT / (mutant.module.replace(".", "/") + ".py")).read_text()
    assert source.count(mutant.old) == 1, f"update {mutant.name} in tests/mutants/mutants.py"
    assert mutant.new != mutant.old
    args = list(mutant.tests)
    while args:
        arg = args.pop(0)
        if arg == "-k":
            args.pop(0)  # the expression
        else:
            assert (ROOT / arg).is_file(), f"{mutant.name}: no test file {arg}"
