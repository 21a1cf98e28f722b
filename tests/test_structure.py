"""The structure-only view and its text language (freecad_img2cad.structure, `img2cad structure`)."""

import argparse
import random

import pytest

from freecad_img2cad import program, structure
from freecad_img2cad.program import Arc, Circle, Extent, Extrusion, Line, Loop, Part, Plane, Profile, Program, Symmetry
from freecad_img2cad.structure import ExtrusionStructure, PartStructure, Structure, StructureSyntaxError
from img2cad import structure_command

SQUARE_WITH_ARC = Loop((0.0, 0.0), (Line((100.0, 0.0)), Arc((100.0, 100.0), 180.0), Line((0.0, 100.0)), Line((0.0, 0.0))))


def _circle(radius, centre=(50.0, 50.0)):
    return Loop(None, (Circle(centre, radius),))


def _chair():
    seat = Part("seat", 0, (Extrusion(Plane((0.0, 0.0, 400.0)), Profile(SQUARE_WITH_ARC, (_circle(10.0),)),
                                      Extent("one_sided", 20.0)),))
    leg = Part("leg", 1, (
        Extrusion(Plane(), Profile(_circle(20.0)), Extent("symmetric", 200.0)),
        Extrusion(Plane(), Profile(_circle(5.0)), Extent("two_sided", 10.0, 5.0), "cut"),
    ))
    prog = Program("chair", (seat, leg), Symmetry("reflection", (0.0, 0.0, 0.0), (1.0, 0.0, 0.0)))
    program.validate(prog)
    return prog


CHAIR_TEXT = """@category chair
@symmetry reflection

# seat 0
<SOL>
L
A
L
L
<SOL>
R
E

# leg 1
<SOL>
R
E symmetric
<CUT>
<SOL>
R
E two_sided
"""


def test_structure_of_a_program_and_its_text():
    s = structure.structure_of(_chair())
    assert s == Structure("chair", (
        PartStructure("seat", 0, (ExtrusionStructure("new", "one_sided", (("L", "A", "L", "L"), ("R",))),)),
        PartStructure("leg", 1, (ExtrusionStructure("new", "symmetric", (("R",),)),
                                 ExtrusionStructure("cut", "two_sided", (("R",),)))),
    ), "reflection")
    assert structure.to_text(s) == CHAIR_TEXT
    assert structure.parse(CHAIR_TEXT) == s


def _random_structure(rng):
    category = rng.choice(program.CATEGORIES + (None,))
    labels = program.VOCABULARY[category] if category else ("seat", "arm_support", "x9", "part_a")
    names = rng.sample([(label, i) for label in labels for i in range(4)], rng.randint(1, 6))
    parts = []
    for label, instance in names:
        extrusions = []
        for k in range(rng.randint(1, 4)):
            op = "new" if k == 0 else rng.choice(("join", "cut"))
            loops = tuple(("R",) if rng.random() < 0.3 else tuple(rng.choice("LA") for _ in range(rng.randint(1, 6)))
                          for _ in range(rng.randint(1, 3)))
            extrusions.append(ExtrusionStructure(op, rng.choice(program.EXTENT_TYPES), loops))
        parts.append(PartStructure(label, instance, tuple(extrusions)))
    symmetry = rng.choice(program.SYMMETRY_TYPES)
    return Structure(category, tuple(parts), symmetry, rng.randint(2, 8) if symmetry == "rotational" else 0)


def test_random_structures_round_trip_exactly():
    rng = random.Random(7)
    for _ in range(300):
        s = _random_structure(rng)
        text = structure.to_text(s)
        back = structure.parse(text)
        assert back == s
        assert structure.to_text(back) == text  # same part order too


def test_equality_is_the_discrete_structure_in_any_part_order():
    s = structure.structure_of(_chair())
    swapped = Structure(s.category, tuple(reversed(s.parts)), s.symmetry)
    assert swapped == s and hash(swapped) == hash(s)
    leg = s.parts[1]
    other_extent = PartStructure("leg", 1, (ExtrusionStructure("new", "one_sided", (("R",),)),) + leg.extrusions[1:])
    assert Structure(s.category, (s.parts[0], other_extent), s.symmetry) != s
    assert Structure(None, s.parts, s.symmetry) != s
    assert Structure(s.category, s.parts) != s  # symmetry none
    assert Structure("chair", s.parts, "rotational", 5) != Structure("chair", s.parts, "rotational", 4)


def test_invalid_structures_cannot_be_built():
    with pytest.raises(ValueError, match="only curve"):
        ExtrusionStructure("new", "one_sided", (("L", "R"),))
    with pytest.raises(ValueError, match="1 to"):
        ExtrusionStructure("new", "one_sided", ((),))
    with pytest.raises(ValueError, match="must be 'new'"):
        PartStructure("leg", 0, (ExtrusionStructure("cut", "one_sided", (("R",),)),))
    with pytest.raises(ValueError, match="lower-case"):
        PartStructure("top panel", 0, (ExtrusionStructure("new", "one_sided", (("R",),)),))
    part = PartStructure("leg", 0, (ExtrusionStructure("new", "one_sided", (("R",),)),))
    with pytest.raises(ValueError, match="duplicate part leg_0"):
        Structure(None, (part, part))
    with pytest.raises(ValueError, match="unknown label 'seat' for category storagefurniture"):
        Structure("storagefurniture", (PartStructure("seat", 0, part.extrusions),))


PAPER_EXAMPLE = """# top panel
<SOL>
L
A
L
A
E

# apron
<SOL>
L
L
L
L
<CUT>
<SOL>
L
L
L
L
E

# leg 1
<SOL>
R
E

# leg 2
<SOL>
R
E
"""


def test_the_papers_example_parses_with_its_cut_kept():
    s = structure.parse(PAPER_EXAMPLE)
    assert [p.name for p in s.parts] == ["top_panel_0", "apron_0", "leg_1", "leg_2"]
    apron = s.parts[1]
    assert apron.extrusions == (ExtrusionStructure("new", "one_sided", (("L",) * 4,)),
                                ExtrusionStructure("cut", "one_sided", (("L",) * 4,)))
    assert s.category is None and s.symmetry == "none"


def test_paper_form_cut_shares_the_extent_of_its_e():
    s = structure.parse("# leg\n<SOL>\nR\n<CUT>\n<SOL>\nR\n<SOL>\nR\nE symmetric\n", "chair")
    assert s.parts[0].extrusions == (ExtrusionStructure("new", "symmetric", (("R",),)),
                                     ExtrusionStructure("cut", "symmetric", (("R",), ("R",))))


def test_official_quirks_slash_labels_c_circles_and_unnumbered_labels():
    text = "// Leg\n<SOL>\nC\nE\n\n// leg 0\n<SOL>\nr\ne\n\n# leg\n\n<SOL>\nl\nl\nl\nE\n```\n"
    s = structure.parse(text, "chair")
    # the explicit 0 is kept; the unnumbered ones take the free numbers in order of appearance
    assert [(p.label, p.instance) for p in s.parts] == [("leg", 1), ("leg", 0), ("leg", 2)]
    assert s.parts[0].extrusions[0].loops == (("R",),)
    assert s.parts[2].extrusions[0].loops == (("L", "L", "L"),)


def test_several_extrusions_and_joins_in_one_block():
    s = structure.parse("# seat 0\n<SOL>\nR\nE\n<SOL>\nL\nA\nE two_sided\n<CUT>\n<SOL>\nR\nE\n<SOL>\nR\nE\n")
    assert [(e.operation, e.extent) for e in s.parts[0].extrusions] == [
        ("new", "one_sided"), ("join", "two_sided"), ("cut", "one_sided"), ("join", "one_sided")]


TEN_LINES = "# seat 0\n<SOL>\nL\nL\nL\nE\n"

ERRORS = [
    (TEN_LINES + "X\n", 7, "line 7: 'X' is not a command (expected L, A, R, <SOL>, <CUT>, E)"),
    ("# seat\n<SOL>\n<SOL>\nL\nL\nL\nE\n", 2, "has no curves"),
    ("# seat\n<SOL>\nL\nL\n<SOL>\nE\n", 5, "has no curves"),
    ("# leg\n<SOL>\nL\nR\nE\n", 4, "only curve of its loop"),
    ("# leg\n<SOL>\nR\nL\nE\n", 4, "only curve of its loop"),
    ("# leg\nE\n", 2, "E before any <SOL>"),
    ("# leg\n<SOL>\nR\nE\nE\n", 5, "E before any <SOL>"),
    ("# leg\n<SOL>\nR\n\n# seat\n<SOL>\nR\nE\n", 2, "has no E"),
    ("# leg\n<SOL>\nR\n", 2, "has no E"),
    ("# leg\n# seat\n<SOL>\nR\nE\n", 1, "has no extrusion"),
    ("# wing 0\n<SOL>\nR\nE\n", 1, "unknown label 'wing' for category chair"),
    ("@category table\n\n# seat 0\n<SOL>\nR\nE\n", 3, "unknown label 'seat' for category table"),
    ("# leg 1\n<SOL>\nR\nE\n\n# leg 1\n<SOL>\nR\nE\n", 6, "duplicate part 'leg 1' (also line 1)"),
    ("# leg\n<SOL>\nR\nE\n@category chair\n", 5, "must come before the first part"),
    ("@category sofa\n", 1, "@category takes one of"),
    ("@category table\n# top\n<SOL>\nR\nE\n", 1, "contradicts the requested category chair"),
    ("@symmetry rotational 1\n", 1, "@symmetry takes"),
    ("@symmetry mirror\n", 1, "@symmetry takes"),
    ("@symmetry none\n@symmetry none\n", 2, "a second @symmetry line (the first is line 1)"),
    ("@colour red\n", 1, "unknown header"),
    ("# leg\n<CUT>\n<SOL>\nR\nE\n", 2, "<CUT> before the first solid"),
    ("# leg\n<SOL>\nR\nE\n<CUT>\nE\n", 5, "<CUT> is not followed by a <SOL> loop"),
    ("# leg\n<SOL>\nR\nE\n<CUT>\n<CUT>\n", 6, "a second <CUT>"),
    ("# leg\nL\n", 2, "L must follow a <SOL> line"),
    ("# leg\n<SOL>\nR\nE\nR\n", 5, "R must follow a <SOL> line"),
    ("<SOL>\nR\nE\n", 1, "comes before the first part label"),
    ("# leg\n<SOL>\nR\nE\n\n<SOL>\nR\nE\n", 6, "blank line inside the block of 'leg'"),
    ("# leg\n<SOL>\nR\nE sideways\n", 4, "E takes no argument or one of"),
    ("# leg\n<SOL> R\nE\n", 2, "is not a command"),
    ("# leg 300\n<SOL>\nR\nE\n", 1, "out of range"),
    ("# leg 123456789012345678901234567890\n<SOL>\nR\nE\n", 1, "out of range"),
    ("# l\u00e9g\n<SOL>\nR\nE\n", 1, "lower-case letters"),
    ("#\n<SOL>\nR\nE\n", 1, "empty part label"),
    ("", 1, "no parts"),
    ("@category chair\n\n", 3, "no parts"),
    ("# leg\n<SOL>\n" + "L\n" * (program.MAX_CURVES_PER_LOOP + 1) + "E\n", program.MAX_CURVES_PER_LOOP + 3,
     "more than %d curves in one loop" % program.MAX_CURVES_PER_LOOP),
    ("# leg\n" + "<SOL>\nR\n" * (program.MAX_LOOPS_PER_PROFILE + 1) + "E\n", 2 * program.MAX_LOOPS_PER_PROFILE + 2,
     "more than %d loops" % program.MAX_LOOPS_PER_PROFILE),
    ("# leg\n" + "<SOL>\nR\nE\n" * (program.MAX_EXTRUSIONS_PER_PART + 1), 3 * program.MAX_EXTRUSIONS_PER_PART + 4,
     "more than %d extrusions" % program.MAX_EXTRUSIONS_PER_PART),
    ("".join("# leg %d\n<SOL>\nR\nE\n" % i for i in range(program.MAX_PARTS)) + "# seat\n<SOL>\nR\nE\n",
     4 * program.MAX_PARTS + 1, "more than %d parts" % program.MAX_PARTS),
    ("".join("# leg %d\n" % i + "<SOL>\nR\nE\n" * program.MAX_EXTRUSIONS_PER_PART
             for i in range(program.MAX_EXTRUSIONS_TOTAL // program.MAX_EXTRUSIONS_PER_PART + 1)),
     (3 * program.MAX_EXTRUSIONS_PER_PART + 1) * (program.MAX_EXTRUSIONS_TOTAL // program.MAX_EXTRUSIONS_PER_PART + 1) + 1,
     "more than %d extrusions" % program.MAX_EXTRUSIONS_TOTAL),
    ("\n" * structure.MAX_LINES, structure.MAX_LINES + 1, "more than %d lines" % structure.MAX_LINES),
    ("# leg\n" + "L" * (structure.MAX_LINE_CHARS + 1) + "\n", 2, "longer than"),
]


@pytest.mark.parametrize("text,line,message", ERRORS)
def test_malformed_text_is_rejected_with_its_line(text, line, message):
    with pytest.raises(StructureSyntaxError) as info:
        structure.parse(text, "chair" if "@category" not in text or "contradicts" in message else None)
    assert info.value.line == line, str(info.value)
    assert message in str(info.value)
    assert str(info.value).startswith("line %d: " % line)


def test_a_label_only_paragraph_belongs_to_the_next_one():
    assert structure.parse("# seat\n\n<SOL>\nR\nE\n").parts[0].name == "seat_0"


GARBAGE = ["X", "E E", "<SOL", "<sol>", "l", "A", "R", "C", "<CUT>", "E", "E symmetric", "E two_sided", "# leg",
           "# leg 1", "// seat 2", "#", "# 5", "@category chair", "@symmetry rotational 3", "@symmetry", "@", "",
           "   ", "\u00e9\u00e8", "\x00", "<SOL>", "<SOL>", "L", "L", "# leg 99999999", "E one_sided", "```",
           "\u2028", "\r", "# a-b", "1", "-", "\t#\tarm_support\t0"]


def test_random_garbage_gives_syntax_errors_with_a_line_number_and_nothing_else():
    rng = random.Random(11)
    parsed = 0
    for _ in range(3000):
        lines = [rng.choice(GARBAGE) for _ in range(rng.randint(0, 30))]
        text = "\n".join(lines)
        try:
            structure.parse(text, rng.choice((None, "chair")))
            parsed += 1
        except StructureSyntaxError as e:
            assert 1 <= e.line <= len(lines) + 1, (text, e)
            assert str(e).startswith("line %d: " % e.line)
    assert parsed > 0  # the mix sometimes forms valid text, so both paths are exercised


def test_one_bad_line_in_a_valid_text_is_reported_at_that_line():
    rng = random.Random(3)
    for _ in range(100):
        lines = structure.to_text(_random_structure(rng)).split("\n")
        k = rng.randrange(len(lines) - 1)
        lines[k] = rng.choice(["X", "<SOLX>", "Q9", "EE", "%"])
        with pytest.raises(StructureSyntaxError) as info:
            structure.parse("\n".join(lines))
        assert info.value.line == k + 1
        assert "is not a command" in info.value.reason


def test_structure_command_prints_each_program_and_reports_bad_files(tmp_path, capsys):
    good = tmp_path / "chair.img2cad.json"
    program.save(_chair(), str(good))
    bad = tmp_path / "broken.img2cad.json"
    bad.write_text("{")
    assert structure_command.main(argparse.Namespace(programs=[str(good)])) == 0
    assert capsys.readouterr().out == CHAIR_TEXT
    assert structure_command.main(argparse.Namespace(programs=[str(bad), str(good), str(good)])) == 1
    out, err = capsys.readouterr()
    assert out == "==> %s <==\n%s\n==> %s <==\n%s" % (good, CHAIR_TEXT, good, CHAIR_TEXT)
    assert str(bad) in err and "not valid JSON" in err
