"""The structure language as a token sequence, and the grammar automaton that makes
constrained decoding always produce text `structure.parse` accepts.

A sequence is
    <BOS> cat:<category> sym:<symmetry> { label:<label> inst:<k> extrusion { [<CUT>] extrusion } } <EOS>
    extrusion = { <SOL> (R | (L|A){1..}) } E:<extent type>
so the category and the symmetry come first, then one block per part. `Grammar.allowed`
lists the tokens that may follow a prefix: it enforces the category's label vocabulary,
unused instance numbers, the size limits (its own and the program format's total of
extrusions) and a token budget, so a decode that follows it always ends with <EOS> inside
`max_len` tokens.
"""

from dataclasses import dataclass

from freecad_img2cad import program, structure

PAD, BOS, EOS = "<PAD>", "<BOS>", "<EOS>"
SOL, CUT = "<SOL>", "<CUT>"
CURVES = ("L", "A")
CIRCLE = "R"
MAX_ORDER = 12  # rotational orders the vocabulary can express
SYMMETRIES = ("none", "reflection") + tuple("rotational %d" % k for k in range(2, MAX_ORDER + 1))


def _labels():
    seen = []
    for category in program.CATEGORIES:
        seen.extend(label for label in program.VOCABULARY[category] if label not in seen)
    return tuple(seen)


@dataclass(frozen=True)
class Limits:
    """Size limits of what the decoder may write (well above the generated data)."""

    max_len: int = 512  # tokens, <BOS> and <EOS> included
    max_parts: int = 48
    max_instances: int = 32  # per label
    max_extrusions: int = 8  # per part
    max_loops: int = 8  # per profile
    max_curves: int = 24  # per loop


class Vocabulary:
    def __init__(self, max_instances=Limits.max_instances):
        self.tokens = ((PAD, BOS, EOS, SOL, CUT, CIRCLE) + CURVES
                       + tuple("E:" + t for t in program.EXTENT_TYPES)
                       + tuple("cat:" + c for c in program.CATEGORIES)
                       + tuple("sym:" + s for s in SYMMETRIES)
                       + tuple("label:" + label for label in _labels())
                       + tuple("inst:%d" % k for k in range(max_instances)))
        self.index = {t: i for i, t in enumerate(self.tokens)}

    def __len__(self):
        return len(self.tokens)

    def id(self, token):
        return self.index[token]

    def encode(self, struct):
        """Token ids of a Structure (category and symmetry must be set / expressible)."""
        if struct.category is None:
            raise ValueError("a training structure needs its category")
        sym = "rotational %d" % struct.order if struct.symmetry == "rotational" else struct.symmetry
        if sym not in SYMMETRIES:
            raise ValueError("symmetry %r is beyond the vocabulary (rotational orders up to %d)" % (sym, MAX_ORDER))
        out = [BOS, "cat:" + struct.category, "sym:" + sym]
        for part in struct.parts:
            out += ["label:" + part.label, "inst:%d" % part.instance]
            for ext in part.extrusions:
                if ext.operation == "cut":
                    out.append(CUT)
                for loop in ext.loops:
                    out.append(SOL)
                    out.extend(loop)
                out.append("E:" + ext.extent)
        out.append(EOS)
        try:
            return [self.index[t] for t in out]
        except KeyError as e:
            raise ValueError("token %s is not in the vocabulary" % e) from None

    def text(self, ids):
        """Structure-language text of a token sequence (what `structure.parse` reads)."""
        lines = []
        for t in (self.tokens[i] for i in ids):
            if t in (PAD, BOS):
                continue
            if t == EOS:
                break
            if t.startswith("cat:"):
                lines.append("@category " + t[4:])
            elif t.startswith("sym:"):
                if t != "sym:none":  # the default, as structure.to_text writes it
                    lines.append("@symmetry " + t[4:])
            elif t.startswith("label:"):
                lines += ["", "# " + t[6:]]
            elif t.startswith("inst:"):
                lines[-1] += " " + t[5:]
            elif t.startswith("E:"):
                lines.append("E" if t == "E:one_sided" else "E " + t[2:])
            else:
                lines.append(t)
        return "\n".join(lines) + "\n"

    def decode(self, ids, category=None):
        """The Structure of a token sequence; raises StructureSyntaxError when it does not parse."""
        return structure.parse(self.text(ids), category)


# ----------------------------------------------------------------------------- grammar automaton

# states: the kind of the last token
(_START, _BOS, _CAT, _SYM, _LABEL, _INST, _CUT, _SOL, _CURVE, _CIRCLE, _E, _DONE) = range(12)
# fewest tokens that must still follow a state, <EOS> included (BOS cat sym label inst <SOL> L E <EOS>)
_TO_FINISH = {_START: 9, _BOS: 8, _CAT: 7, _SYM: 6, _LABEL: 5, _INST: 4, _CUT: 4, _SOL: 3, _CURVE: 2,
              _CIRCLE: 2, _E: 1, _DONE: 0}


class Grammar:
    """Token automaton over one sequence. `allowed()` -> token ids; `step(id)` advances."""

    def __init__(self, vocab, category=None, limits=Limits()):
        if category is not None and category not in program.CATEGORIES:
            raise ValueError("unknown category %r (expected one of: %s)" % (category, ", ".join(program.CATEGORIES)))
        self.vocab, self.limits, self.category = vocab, limits, category
        self.state = _START
        self.length = 0  # tokens so far
        self.parts = 0
        self.used = {}  # label -> set of instances
        self.label = None
        self.extrusions = self.loops = self.curves = 0
        self.total_extrusions = 0
        v = vocab.id
        self._ids = {name: v(name) for name in (BOS, EOS, SOL, CUT, CIRCLE) + CURVES}
        self._extents = [v("E:" + t) for t in program.EXTENT_TYPES]
        self._symmetries = [v("sym:" + s) for s in SYMMETRIES]
        self._instances = [v("inst:%d" % k) for k in range(limits.max_instances)]
        self._kinds = [_kind(t) for t in vocab.tokens]

    def copy(self):
        twin = object.__new__(Grammar)
        twin.__dict__.update(self.__dict__)
        twin.used = {label: set(k) for label, k in self.used.items()}
        return twin

    @property
    def done(self):
        return self.state == _DONE

    def _labels(self):
        if self.parts >= self.limits.max_parts or self.total_extrusions >= program.MAX_EXTRUSIONS_TOTAL:
            return []  # a new part brings an extrusion
        return [self.vocab.id("label:" + label) for label in program.VOCABULARY[self.category]
                if len(self.used.get(label, ())) < self.limits.max_instances]

    def _successors(self):
        s, ids, lim = self.state, self._ids, self.limits
        if s == _START:
            return [ids[BOS]]
        if s == _BOS:
            return [self.vocab.id("cat:" + c) for c in ((self.category,) if self.category else program.CATEGORIES)]
        if s == _CAT:
            return list(self._symmetries)
        if s == _SYM:
            return self._labels()
        if s == _LABEL:
            taken = self.used.get(self.label, set())
            return [t for k, t in enumerate(self._instances) if k not in taken]
        if s in (_INST, _CUT):
            return [ids[SOL]]
        if s == _SOL:
            return [ids["L"], ids["A"], ids[CIRCLE]]
        more_loops = [ids[SOL]] if self.loops < lim.max_loops else []
        if s == _CURVE:
            curves = [ids["L"], ids["A"]] if self.curves < lim.max_curves else []
            return curves + more_loops + self._extents
        if s == _CIRCLE:
            return more_loops + self._extents
        if s == _E:
            room = self.extrusions < lim.max_extrusions and self.total_extrusions < program.MAX_EXTRUSIONS_TOTAL
            more = [ids[CUT], ids[SOL]] if room else []
            return more + self._labels() + [ids[EOS]]
        return []

    def allowed(self):
        """Ids that may come next and still leave room to finish inside max_len."""
        room = self.limits.max_len - self.length
        return [t for t in self._successors() if 1 + _TO_FINISH[self._kinds[t]] <= room]

    def step(self, t):
        if t not in self.allowed():
            raise ValueError("token %s is not allowed here" % self.vocab.tokens[t])
        token, kind = self.vocab.tokens[t], self._kinds[t]
        if kind == _CAT:
            self.category = token[4:]
        elif kind == _LABEL:
            self.label = token[6:]
            self.parts += 1
        elif kind == _INST:
            self.used.setdefault(self.label, set()).add(int(token[5:]))
        elif kind == _SOL:
            if self.state in (_INST, _CUT, _E):  # a new extrusion begins
                self.extrusions = 1 if self.state == _INST else self.extrusions + 1
                self.total_extrusions += 1
                self.loops = 0
            self.loops += 1
            self.curves = 0
        elif kind == _CURVE:
            self.curves += 1
        self.state = kind
        self.length += 1


def _kind(token):
    """The automaton state a token leads to."""
    fixed = {BOS: _BOS, EOS: _DONE, SOL: _SOL, CUT: _CUT, CIRCLE: _CIRCLE, PAD: _START}
    if token in fixed:
        return fixed[token]
    if token in CURVES:
        return _CURVE
    prefix = token.split(":", 1)[0]
    return {"cat": _CAT, "sym": _SYM, "label": _LABEL, "inst": _INST, "E": _E}[prefix]
