"""Property-based fuzzing of the program reader and validator and of the structure language.

Whatever the text, `program.loads` either returns a program that round-trips (write, read: the
same program) or raises a ProgramError whose message starts with where it is (a field path, or
the source for the document as a whole) — never another exception. The inputs are random JSON
values and mutations of the valid examples in examples/*.img2cad.json: deleted and duplicated
keys, wrong types, huge, tiny, non-finite and perturbed numbers, deep nesting, long strings.
The structure parsers (`structure.parse`, stage 1's `repair_text`) raise only
StructureSyntaxError, and what they accept writes back to text that parses to the same structure.

The bounded "ci" profile of tests/conftest.py runs by default; for a long run:

    HYPOTHESIS_PROFILE=long .venv/bin/python -m pytest -q tests/test_fuzz_*.py
"""

import glob
import json
import os

import numpy as np
from hypothesis import example, given
from hypothesis import strategies as st

from freecad_img2cad import program as P
from freecad_img2cad import structure

from conftest import EXAMPLES

EXAMPLE_FILES = sorted(glob.glob(os.path.join(EXAMPLES, "*.img2cad.json")))
EXAMPLE_DATA = [json.load(open(path)) for path in EXAMPLE_FILES]


class Pairs(list):
    """A JSON object written from its (key, value) pairs, so a key can appear twice."""


def to_json(value):
    """JSON text of nested dicts, Pairs, lists and scalars (NaN and Infinity as JSON extensions)."""
    if isinstance(value, (dict, Pairs)):
        items = value.items() if isinstance(value, dict) else value
        return "{" + ", ".join("%s: %s" % (json.dumps(k), to_json(v)) for k, v in items) + "}"
    if isinstance(value, list):
        return "[" + ", ".join(to_json(v) for v in value) + "]"
    return json.dumps(value)


NUMBERS = st.one_of(
    st.integers(), st.integers(min_value=10 ** 18, max_value=10 ** 400), st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -0.0, 1e-9, 5e-4, 1e-3, -1.0, 1e5, 1e5 + 1, 1e300, 10 ** 400, -(10 ** 400)]))
SCALARS = st.one_of(st.none(), st.booleans(), NUMBERS, st.text(max_size=20),
                    st.sampled_from(["", "x" * 5000, "seat", "leg", "line", "arc", "circle", "new", "cut", "join",
                                     "one_sided", "two_sided", "chair", "table", "img2cad-program"]))
JSON_VALUES = st.recursive(SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=10), inner, max_size=5)), max_leaves=20)


def nested(depth):
    return "[" * depth + "]" * depth


def assert_reader_contract(text):
    """Accepted: round-trips. Refused: a ProgramError that says where. Anything else propagates."""
    try:
        prog = P.loads(text, source="fuzz")
    except P.ProgramError as e:
        assert e.path, "no place named: %s" % e
        assert str(e).startswith(e.path)
        return None
    again = P.loads(P.dumps(prog))
    assert P.to_dict(again) == P.to_dict(prog)
    return prog


# ----------------------------------------------------------------------------- random documents


@given(JSON_VALUES)
def test_random_json_values_are_refused_with_a_place(value):
    assert_reader_contract(to_json(value))


@given(st.text(max_size=200))
def test_random_text_is_refused_with_a_place(text):
    assert_reader_contract(text)


@given(st.integers(min_value=1, max_value=100000))
def test_deep_nesting_is_refused_with_a_place(depth):
    assert_reader_contract(nested(depth))
    assert_reader_contract('{"format": "img2cad-program", "version": 1, "category": "chair", "parts": %s}' % nested(depth))


# ----------------------------------------------------------------------------- mutated examples


def locations(value, path=()):
    """Every (path, value) in a decoded document, the document itself first."""
    out = [(path, value)]
    if isinstance(value, dict):
        for k, v in value.items():
            out += locations(v, path + (k,))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            out += locations(v, path + (i,))
    return out


def replaced(doc, path, make):
    """A copy of doc with the value at `path` replaced by make(old value)."""
    if not path:
        return make(doc)
    copy = dict(doc) if isinstance(doc, dict) else list(doc)
    copy[path[0]] = replaced(doc[path[0]], path[1:], make)
    return copy


def delete_key(value, draw):
    if not isinstance(value, dict) or not value:
        return value
    key = draw(st.sampled_from(sorted(value)))
    return {k: v for k, v in value.items() if k != key}


def duplicate_key(value, draw):
    if not isinstance(value, dict) or not value:
        return value
    key = draw(st.sampled_from(sorted(value)))
    return Pairs(list(value.items()) + [(key, draw(st.one_of(st.just(value[key]), SCALARS)))])


def perturb_number(value, draw):
    if isinstance(value, int) and not isinstance(value, bool):
        return draw(st.sampled_from([value - 1, value + 1, -value, value * 10 ** 6]))
    if not isinstance(value, float):
        return draw(NUMBERS)
    return draw(st.sampled_from([value * 1e-7, value * (1 + 1e-9), -value, value + 1e-4, value * 1e6, value / 3.0]))


def wrong_type(value, draw):
    return draw(JSON_VALUES)


def shorten_list(value, draw):
    if not isinstance(value, list) or not value:
        return value
    del_at = draw(st.integers(0, len(value) - 1))
    return value[:del_at] + value[del_at + 1:]


def repeat_list(value, draw):
    if not isinstance(value, list) or not value:
        return value
    return value + value * draw(st.integers(1, 300))


MUTATIONS = [delete_key, duplicate_key, perturb_number, wrong_type, shorten_list, repeat_list]


@st.composite
def mutated_examples(draw):
    doc = draw(st.sampled_from(EXAMPLE_DATA))
    for _ in range(draw(st.integers(1, 3))):
        spots = locations(doc)
        path, _ = draw(st.sampled_from(spots))
        mutation = draw(st.sampled_from(MUTATIONS))
        doc = replaced(doc, path, lambda value: mutation(value, draw))
    return doc


@given(mutated_examples())
def test_mutated_examples_are_refused_with_a_place_or_round_trip(doc):
    assert_reader_contract(to_json(doc))


@given(st.sampled_from(EXAMPLE_DATA), st.floats(min_value=1e-6, max_value=1e3), st.integers(0, 2 ** 32 - 1))
def test_jittered_examples_refuse_or_round_trip(doc, scale, seed):
    """Every number of an example moved a little: slivers, open loops and crossings appear at random."""
    rng = np.random.default_rng(seed)

    def jitter(value):
        if isinstance(value, bool):
            return value
        if isinstance(value, float):
            return value + float(rng.normal(0.0, scale))
        if isinstance(value, dict):
            return {k: (v if k in ("instance", "version", "order") else jitter(v)) for k, v in value.items()}
        if isinstance(value, list):
            return [jitter(v) for v in value]
        return value

    assert_reader_contract(to_json(jitter(doc)))


# ----------------------------------------------------------------------------- the structure language

LINES = st.one_of(
    st.sampled_from(["<SOL>", "L", "A", "R", "C", "E", "E symmetric", "E two_sided", "E sideways", "<CUT>", "",
                     "# seat 0", "# seat 0", "# leg", "# leg 3", "# top 999999", "# leg " + "9" * 5000, "// back",
                     "@category chair", "@category table", "@category lamp", "@symmetry reflection",
                     "@symmetry rotational 3", "@symmetry rotational 99", "```", "#", "x" * 5000]),
    st.text(max_size=12))


@given(st.lists(LINES, max_size=60), st.sampled_from([None] + list(P.CATEGORIES)))
@example(["# leg " + "9" * 5000, "<SOL>", "R", "E"], "chair")
def test_structure_text_parses_or_raises_its_documented_error(lines, category):
    text = "\n".join(lines)
    try:
        parsed = structure.parse(text, category)
    except structure.StructureSyntaxError as e:
        assert e.line >= 1
        return
    assert structure.parse(structure.to_text(parsed), category) == parsed


class FixedEmbedding:
    """A stand-in for MiniLM: each name's vector is its letter counts (no model download)."""

    def __call__(self, names):
        out = np.zeros((len(names), 27))
        for i, name in enumerate(names):
            for ch in name:
                out[i, (ord(ch) - 97) if "a" <= ch <= "z" else 26] += 1.0
        return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-9)


@given(st.lists(LINES, max_size=60), st.sampled_from([None] + list(P.CATEGORIES)))
@example(["# leg " + "9" * 5000, "<SOL>", "R", "E"], "chair")  # int() of 5000 digits raised ValueError
def test_repairing_vlm_text_gives_a_structure_or_its_documented_error(lines, category):
    from img2cad.stage1 import repair

    try:
        parsed, notes = repair.repair_text("\n".join(lines), category, repair.LabelMapper(FixedEmbedding()))
    except structure.StructureSyntaxError as e:
        assert e.line >= 1
        return
    assert structure.parse(structure.to_text(parsed)) == parsed
