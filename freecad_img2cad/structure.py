"""The structure-only view of a CAD program, and its text language.

Stage 1 predicts only the discrete structure of an object: its category, its
symmetry type and, per part, the label, the instance and, per extrusion, the
operation, the extent type and the command types of every loop (L line, A arc,
R circle). `structure_of` takes that view of a Program; `to_text` and `parse`
write and read the paper's structure language, extended so the text carries all
of the view:

    @category table
    @symmetry reflection

    # top 0
    <SOL>
    L
    A
    L
    A
    E

    # leg 0
    <SOL>
    R
    E symmetric
    <CUT>
    <SOL>
    R
    E

A block per part starts with a `# <label> <instance>` comment; each extrusion is
one `<SOL>` line per loop with one command letter per line, closed by `E`,
`E symmetric` or `E two_sided`; a cut extrusion is preceded by `<CUT>`; a part's
first extrusion is 'new', its later non-cut ones 'join'. `parse` also reads the
paper's own forms: `<CUT>` after the base loops and before the single base `E`
(the loops after it form a cut extrusion sharing that E), `// label` comments,
`C` for a circle, labels without an instance number (numbered in order of
appearance per label). Unlike the official parser it never drops a `<CUT>` and
never lets a repeated label overwrite an earlier part.

Standard library only: FreeCAD's Python and the inference venv share it.
"""

import re
from dataclasses import dataclass
from typing import Optional

from . import program

CURVE_TYPES = ("L", "A", "R")
MAX_LINES = 4 * program.MAX_CURVES_TOTAL  # a valid structure needs fewer than 3 lines a curve
MAX_LINE_CHARS = 4096
MAX_LABEL_CHARS = 64

_LETTERS = {program.Line: "L", program.Arc: "A", program.Circle: "R"}
_COMMANDS = ("L", "A", "R", "C", "<SOL>", "<CUT>", "E")
_EXPECTED = "expected L, A, R, <SOL>, <CUT>, E"
_LABEL = re.compile(r"[a-z][a-z0-9_]*\Z")
_NUMBER = re.compile(r"[0-9]{1,6}\Z")


class StructureSyntaxError(ValueError):
    """Structure text is malformed: `line` (1-based) says where, `reason` why."""

    def __init__(self, line, reason):
        self.line = line
        self.reason = reason
        super().__init__("line %d: %s" % (line, reason))


# ----------------------------------------------------------------------------- data


@dataclass(frozen=True)
class ExtrusionStructure:
    operation: str  # new, join or cut
    extent: str  # one_sided, symmetric or two_sided
    loops: tuple  # per loop a tuple of curve types, e.g. ("L", "A", "L", "A") or ("R",)

    def __post_init__(self):
        _require(self.operation in program.OPERATIONS, "unknown operation %r" % (self.operation,))
        _require(self.extent in program.EXTENT_TYPES, "unknown extent type %r" % (self.extent,))
        _require(isinstance(self.loops, tuple) and 1 <= len(self.loops) <= program.MAX_LOOPS_PER_PROFILE,
                 "an extrusion needs 1 to %d loops" % program.MAX_LOOPS_PER_PROFILE)
        for loop in self.loops:
            _require(isinstance(loop, tuple) and 1 <= len(loop) <= program.MAX_CURVES_PER_LOOP,
                     "a loop needs 1 to %d curves" % program.MAX_CURVES_PER_LOOP)
            _require(all(c in CURVE_TYPES for c in loop), "curve types are L, A and R, got %s" % _quote(loop))
            _require("R" not in loop or len(loop) == 1, "a circle (R) must be the only curve of its loop")


@dataclass(frozen=True)
class PartStructure:
    label: str
    instance: int
    extrusions: tuple  # of ExtrusionStructure

    def __post_init__(self):
        _require(_label_problem(self.label) is None, _label_problem(self.label))
        _require(isinstance(self.instance, int) and not isinstance(self.instance, bool)
                 and 0 <= self.instance < program.MAX_PARTS,
                 "instance must be an integer from 0 to %d, got %r" % (program.MAX_PARTS - 1, self.instance))
        _require(isinstance(self.extrusions, tuple) and 1 <= len(self.extrusions) <= program.MAX_EXTRUSIONS_PER_PART,
                 "part %s needs 1 to %d extrusions" % (self.name, program.MAX_EXTRUSIONS_PER_PART))
        _require(all(isinstance(e, ExtrusionStructure) for e in self.extrusions), "extrusions must be ExtrusionStructure")
        _require(self.extrusions[0].operation == "new", "the first extrusion of part %s must be 'new'" % self.name)
        _require(all(e.operation != "new" for e in self.extrusions[1:]),
                 "only the first extrusion of part %s is 'new'; later ones are 'join' or 'cut'" % self.name)

    @property
    def name(self):
        return "%s_%d" % (self.label, self.instance)


@dataclass(frozen=True, eq=False)
class Structure:
    """Equality means "same discrete structure": parts compare by (label, instance), in any order."""

    category: Optional[str]  # None when not known
    parts: tuple  # of PartStructure
    symmetry: str = "none"  # none, reflection or rotational
    order: int = 0  # rotational only: the number of copies

    def __post_init__(self):
        _require(self.category is None or self.category in program.CATEGORIES,
                 "unknown category %r (expected one of: %s)" % (self.category, ", ".join(program.CATEGORIES)))
        _require(self.symmetry in program.SYMMETRY_TYPES, "unknown symmetry type %r" % (self.symmetry,))
        if self.symmetry == "rotational":
            _require(isinstance(self.order, int) and 2 <= self.order <= program.MAX_ORDER,
                     "rotational symmetry needs an order from 2 to %d, got %r" % (program.MAX_ORDER, self.order))
        else:
            _require(self.order == 0, "only rotational symmetry has an order")
        _require(isinstance(self.parts, tuple) and 1 <= len(self.parts) <= program.MAX_PARTS,
                 "a structure needs 1 to %d parts" % program.MAX_PARTS)
        _require(all(isinstance(p, PartStructure) for p in self.parts), "parts must be PartStructure")
        names = set()
        for part in self.parts:
            if self.category is not None:
                _require(part.label in program.VOCABULARY[self.category], _vocabulary_problem(part.label, self.category))
            _require(part.name not in names, "duplicate part %s" % part.name)
            names.add(part.name)
        extrusions = sum(len(p.extrusions) for p in self.parts)
        _require(extrusions <= program.MAX_EXTRUSIONS_TOTAL, "more than %d extrusions" % program.MAX_EXTRUSIONS_TOTAL)
        curves = sum(len(loop) for p in self.parts for e in p.extrusions for loop in e.loops)
        _require(curves <= program.MAX_CURVES_TOTAL, "more than %d curves" % program.MAX_CURVES_TOTAL)

    def _key(self):
        return (self.category, self.symmetry, self.order,
                tuple(sorted(self.parts, key=lambda p: (p.label, p.instance))))

    def __eq__(self, other):
        if not isinstance(other, Structure):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self):
        return hash(self._key())


def _require(condition, reason):
    if not condition:
        raise ValueError(reason)


def _label_problem(label):
    if isinstance(label, str) and len(label) <= MAX_LABEL_CHARS and _LABEL.match(label):
        return None
    return ("part label %s must be lower-case letters, digits and underscores starting with a letter "
            "(at most %d characters)" % (_quote(label), MAX_LABEL_CHARS))


def _vocabulary_problem(label, category):
    return "unknown label %r for category %s (known: %s)" % (
        label, category, ", ".join(program.VOCABULARY[category]))


def _quote(value):
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


# ----------------------------------------------------------------------------- program -> structure, text


def structure_of(prog):
    """The discrete structure of a Program (what stage 1 predicts)."""
    parts = tuple(
        PartStructure(p.label, p.instance, tuple(
            ExtrusionStructure(e.operation, e.extent.type,
                               tuple(tuple(_LETTERS[type(c)] for c in loop.curves) for loop in e.profile.loops))
            for e in p.extrusions))
        for p in prog.parts)
    return Structure(prog.category, parts, prog.symmetry.type, prog.symmetry.order)


def to_text(structure):
    """The structure language text of a Structure; `parse` reads it back exactly."""
    lines = []
    if structure.category is not None:
        lines.append("@category " + structure.category)
    if structure.symmetry == "rotational":
        lines.append("@symmetry rotational %d" % structure.order)
    elif structure.symmetry != "none":
        lines.append("@symmetry " + structure.symmetry)
    for part in structure.parts:
        if lines:
            lines.append("")
        lines.append("# %s %d" % (part.label, part.instance))
        for ext in part.extrusions:
            if ext.operation == "cut":
                lines.append("<CUT>")
            for loop in ext.loops:
                lines.append("<SOL>")
                lines.extend(loop)
            lines.append("E" if ext.extent == "one_sided" else "E " + ext.extent)
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- text -> structure


def parse(text, category=None):
    """Read structure text. `category` (when known) checks the labels against its vocabulary;
    an `@category` line in the text must agree with it. Raises StructureSyntaxError."""
    if category is not None and category not in program.CATEGORIES:
        raise ValueError("unknown category %r (expected one of: %s)" % (category, ", ".join(program.CATEGORIES)))
    if not isinstance(text, str):
        raise TypeError("structure text must be str, got %s" % type(text).__name__)
    return _Parser(category).run(text)


class _Block:
    """A part block being read: finished extrusions, and loops still waiting for their E."""

    def __init__(self, line, label, number):
        self.line, self.label, self.number = line, label, number
        self.extrusions = []
        self.pending = []  # [is_cut, [loop, ...]] per extrusion waiting for the next E
        self.pending_line = None  # where the first waiting loop started
        self.loop = None  # the loop being filled, a list of letters; None between loops
        self.loop_line = None
        self.cut_line = None  # a <CUT> still waiting for its <SOL>

    @property
    def title(self):
        return self.label if self.number is None else "%s %d" % (self.label, self.number)

    @property
    def started(self):
        return bool(self.extrusions or self.pending or self.cut_line)

    def start_loop(self, n):
        self._end_loop()
        if self.cut_line is not None or not self.pending:
            self.pending.append([self.cut_line is not None, []])
            if self.pending_line is None:
                self.pending_line = n
        loops = self.pending[-1][1]
        if len(loops) >= program.MAX_LOOPS_PER_PROFILE:
            raise StructureSyntaxError(n, "more than %d loops in one profile" % program.MAX_LOOPS_PER_PROFILE)
        self.loop, self.loop_line, self.cut_line = [], n, None
        loops.append(self.loop)

    def add_curve(self, n, letter):
        if self.loop is None:
            raise StructureSyntaxError(n, "%s must follow a <SOL> line (a loop starts with <SOL>)" % letter)
        if self.loop and (letter == "R" or "R" in self.loop):
            raise StructureSyntaxError(n, "a circle (R) must be the only curve of its loop")
        if len(self.loop) >= program.MAX_CURVES_PER_LOOP:
            raise StructureSyntaxError(n, "more than %d curves in one loop" % program.MAX_CURVES_PER_LOOP)
        self.loop.append(letter)

    def cut(self, n):
        self._end_loop()
        if self.cut_line is not None:
            raise StructureSyntaxError(n, "a second <CUT> before the <SOL> of the first (line %d)" % self.cut_line)
        if not self.extrusions and not self.pending:
            raise StructureSyntaxError(n, "<CUT> before the first solid of part %r: a part starts with "
                                          "a 'new' extrusion" % self.title)
        self.cut_line = n

    def extrude(self, n, words):
        self._end_loop()
        if self.cut_line is not None:
            raise StructureSyntaxError(self.cut_line, "<CUT> is not followed by a <SOL> loop")
        if not self.pending:
            raise StructureSyntaxError(n, "E before any <SOL>: nothing to extrude since %s"
                                          % ("the previous E" if self.extrusions else "the part label"))
        extent = words[0].lower() if len(words) == 1 else None
        if len(words) > 1 or (words and extent not in program.EXTENT_TYPES):
            raise StructureSyntaxError(n, "E takes no argument or one of: %s" % ", ".join(program.EXTENT_TYPES))
        if len(self.extrusions) + len(self.pending) > program.MAX_EXTRUSIONS_PER_PART:
            raise StructureSyntaxError(n, "part %r has more than %d extrusions"
                                       % (self.title, program.MAX_EXTRUSIONS_PER_PART))
        for is_cut, loops in self.pending:
            operation = "cut" if is_cut else ("join" if self.extrusions else "new")
            self.extrusions.append(_build(n, ExtrusionStructure, operation, extent or "one_sided",
                                          tuple(tuple(loop) for loop in loops)))
        self.pending, self.pending_line = [], None

    def finish(self):
        """Check the block is complete when the next label or the end of the text arrives."""
        self._end_loop()
        if self.cut_line is not None:
            raise StructureSyntaxError(self.cut_line, "<CUT> is not followed by a <SOL> loop")
        if self.pending:
            raise StructureSyntaxError(self.pending_line, "the profile started here has no E "
                                                          "(block %r ends without one)" % self.title)
        if not self.extrusions:
            raise StructureSyntaxError(self.line, "part %r has no extrusion (expected <SOL> loops and an E)"
                                       % self.title)

    def _end_loop(self):
        if self.loop is not None and not self.loop:
            raise StructureSyntaxError(self.loop_line, "the loop started here has no curves")
        self.loop = None


class _Parser:
    def __init__(self, category):
        self.category = category
        self.header_lines = {}  # "@category" / "@symmetry" -> line
        self.symmetry, self.order = "none", 0
        self.blocks = []
        self.block = None
        self.numbered = {}  # (label, number) -> line
        self.after_blank = False

    def run(self, text):
        if len(text) > program.MAX_FILE_BYTES:
            raise StructureSyntaxError(1, "the text has %d characters, the limit is %d"
                                       % (len(text), program.MAX_FILE_BYTES))
        lines = text.split("\n")
        if len(lines) > MAX_LINES:
            raise StructureSyntaxError(MAX_LINES + 1, "the text has more than %d lines" % MAX_LINES)
        for n, raw in enumerate(lines, 1):
            if len(raw) > MAX_LINE_CHARS:
                raise StructureSyntaxError(n, "the line is longer than %d characters" % MAX_LINE_CHARS)
            self.line(n, raw.strip())
        last = len(lines)
        if self.block is None:
            raise StructureSyntaxError(last, "no parts: expected a part label (# label) with <SOL> loops and E")
        self.block.finish()
        self.blocks.append(self.block)
        return self.structure(last)

    def line(self, n, s):
        if not s:
            self.after_blank = True
            return
        if s.startswith("```"):
            return  # code fences around a model's answer
        if s.startswith("@"):
            self.header(n, s)
        elif s.startswith("#") or s.startswith("//"):
            self.label(n, s[1:] if s.startswith("#") else s[2:])
        else:
            self.command(n, s)
        self.after_blank = False

    def header(self, n, s):
        if self.block is not None:
            raise StructureSyntaxError(n, "header lines (@...) must come before the first part")
        words = s.split()
        key, args = words[0], [w.lower() for w in words[1:]]
        if key not in ("@category", "@symmetry"):
            raise StructureSyntaxError(n, "unknown header %s (expected @category or @symmetry)" % _quote(key))
        if key in self.header_lines:
            raise StructureSyntaxError(n, "a second %s line (the first is line %d)" % (key, self.header_lines[key]))
        self.header_lines[key] = n
        if key == "@category":
            if len(args) != 1 or args[0] not in program.CATEGORIES:
                raise StructureSyntaxError(n, "@category takes one of: %s" % ", ".join(program.CATEGORIES))
            if self.category is not None and args[0] != self.category:
                raise StructureSyntaxError(n, "@category %s contradicts the requested category %s"
                                           % (args[0], self.category))
            self.category = args[0]
        elif args[:1] == ["rotational"] and len(args) == 2 and _NUMBER.match(args[1]) \
                and 2 <= int(args[1]) <= program.MAX_ORDER:
            self.symmetry, self.order = "rotational", int(args[1])
        elif len(args) == 1 and args[0] in ("none", "reflection"):
            self.symmetry = args[0]
        else:
            raise StructureSyntaxError(n, "@symmetry takes none, reflection or 'rotational N' with N from 2 to %d"
                                       % program.MAX_ORDER)

    def label(self, n, text):
        words = text.lower().split()
        if not words:
            raise StructureSyntaxError(n, "empty part label")
        number = None
        if len(words) > 1 and re.fullmatch(r"[0-9]+", words[-1]):
            if not _NUMBER.match(words[-1]) or int(words[-1]) >= program.MAX_PARTS:
                raise StructureSyntaxError(n, "instance %s is out of range (0 to %d)"
                                           % (_quote(words[-1]), program.MAX_PARTS - 1))
            number = int(words.pop())
        label = "_".join(words)
        if _label_problem(label):
            raise StructureSyntaxError(n, _label_problem(label))
        if self.category is not None and label not in program.VOCABULARY[self.category]:
            raise StructureSyntaxError(n, _vocabulary_problem(label, self.category))
        if number is not None:
            if (label, number) in self.numbered:
                raise StructureSyntaxError(n, "duplicate part '%s %d' (also line %d)"
                                           % (label, number, self.numbered[(label, number)]))
            self.numbered[(label, number)] = n
        if self.block is not None:
            self.block.finish()
            self.blocks.append(self.block)
        if len(self.blocks) >= program.MAX_PARTS:
            raise StructureSyntaxError(n, "more than %d parts" % program.MAX_PARTS)
        self.block = _Block(n, label, number)

    def command(self, n, s):
        words = s.split()
        head = words[0].upper()
        if head not in _COMMANDS or (len(words) > 1 and head != "E"):
            raise StructureSyntaxError(n, "%s is not a command (%s)" % (_quote(s), _EXPECTED))
        block = self.block
        if block is None:
            raise StructureSyntaxError(n, "%s comes before the first part label (# label)" % head)
        if self.after_blank and block.started:
            raise StructureSyntaxError(n, "blank line inside the block of %r: a new block must start "
                                          "with a part label (# label)" % block.title)
        if head == "<SOL>":
            block.start_loop(n)
        elif head == "<CUT>":
            block.cut(n)
        elif head == "E":
            block.extrude(n, words[1:])
        else:
            block.add_curve(n, "R" if head == "C" else head)

    def structure(self, last):
        used = {}
        for b in self.blocks:
            if b.number is not None:
                used.setdefault(b.label, set()).add(b.number)
        parts = []
        for b in self.blocks:
            number = b.number
            if number is None:  # the smallest instance its label has not used yet
                taken = used.setdefault(b.label, set())
                number = min(set(range(len(taken) + 1)) - taken)
                taken.add(number)
            parts.append(_build(b.line, PartStructure, b.label, number, tuple(b.extrusions)))
        return _build(last, Structure, self.category, tuple(parts), self.symmetry, self.order)


def _build(line, cls, *args):
    """Construct a dataclass, turning a broken invariant into an error at `line`."""
    try:
        return cls(*args)
    except ValueError as e:
        raise StructureSyntaxError(line, str(e)) from None
