"""The defect catalogue (tests/mutants.py): every mutant killed by the fast tests. Behind the ``mutants`` marker,
outside the default run: ``pytest -m mutants`` (about 4 minutes on 2 cores)."""
import pytest

import mutants


@pytest.mark.mutants
def test_every_mutant_of_the_catalogue_is_killed():
    outcomes = mutants.run(list(mutants.CATALOGUE))
    alive = {o.mutant.name: f"{o.status}: {o.detail}" for o in outcomes if o.status != "killed"}
    assert not alive, alive


def test_catalogue_anchors_are_in_the_code():
    """Cheap: every mutant still finds its anchors (the code it breaks has not moved)."""
    missing = {m.name: mutants.missing_anchors((mutants.ROOT / m.module).read_text(), m.edits)
               for m in mutants.CATALOGUE}
    assert not {k: v for k, v in missing.items() if v}, missing
