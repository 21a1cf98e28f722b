"""Repair of imperfect VLM structure text (MiniLM maps unknown labels)."""
import pytest

from freecad_img2cad import structure
from img2cad.stage1 import repair

ANSWER = """Sure! Here is the structure of the table:
```
# Table Top
<SOL>
L
L
L
L
E

# legs (front)
<SOL>
R

E
# leg 0
<SOL>
R
E
<CUT>
<SOL>
R
E
# leg 0
<SOL>
R
E
# Crossbar
<SOL>
L
L
L
L
E
```
"""


@pytest.fixture(scope="module")
def mapper():
    return repair.LabelMapper()  # the real MiniLM embeddings


def test_chatter_labels_duplicates_and_cuts_are_repaired(mapper):
    found, notes = repair.repair_text(ANSWER, None, mapper)
    assert found.category == "table"  # inferred from the labels
    assert [p.name for p in found.parts] == ["top_0", "leg_0", "leg_1", "leg_2", "bar_0"]
    assert [e.operation for e in found.parts[2].extrusions] == ["new", "cut"]  # the cut stays a cut
    text = "\n".join(notes)
    assert "dropped 1 line" in text and "inferred" in text and "blank line" in text
    assert "duplicate part leg 0 renumbered to leg 2" in text
    assert "'Crossbar' mapped to 'bar' (embedding similarity" in text


def test_clean_text_needs_no_notes(mapper):
    text = "@category chair\n@symmetry reflection\n\n# seat 0\n<SOL>\nL\nL\nL\nL\nE\n"
    found, notes = repair.repair_text(text, "chair", mapper)
    assert notes == [] and found == structure.parse(text)


def test_a_contradicting_header_and_a_bad_symmetry_are_ignored_with_a_note(mapper):
    text = "@category table\n@symmetry mirror\n# back\n<SOL>\nR\nE\n"
    found, notes = repair.repair_text(text, "chair", mapper)
    assert found.category == "chair" and found.symmetry == "none"
    assert any("ignored @category table" in n for n in notes) and any("ignored @symmetry" in n for n in notes)


def test_unrepairable_text_retries_then_falls_back(mapper):
    asked = []
    fixed = "# seat\n<SOL>\nR\nE\n"
    found, notes, fell_back = repair.resolve("# seat\nE\n", "chair", None, lambda why: asked.append(why) or fixed,
                                             None, mapper)
    assert not fell_back and [p.name for p in found.parts] == ["seat_0"] and "E before any <SOL>" in asked[0]
    backup = structure.parse(fixed, "chair")
    found, notes, fell_back = repair.resolve("nothing", "chair", None, lambda why: "still nothing",
                                             lambda image, cat: backup, mapper)
    assert fell_back and found is backup and notes[-1] == "used the built-in predictor instead"
    with pytest.raises(structure.StructureSyntaxError, match="did not parse"):
        repair.resolve("nothing", "chair", None, None, None, mapper)
