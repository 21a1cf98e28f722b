"""Programs as per-part command rows for the TrAssembler, and back.

Each part becomes a list of rows, one per extrusion (`ext`), loop start (`sol`) and
curve (`line`, `arc`, `circle`), in program order. Every row has ARGS columns; which
columns a row uses is fixed by the structure alone (the *mask*), so stage 2 predicts
exactly the unmasked numbers and copies everything else (operation, extent type,
curve types) from the structure:

    ext    origin x y z, normal x y z, sketch x-axis x y z, distance, distance2 (two_sided only)
    line   end u v
    arc    end u v, sweep (degrees, positive counter-clockwise)
    circle centre u v, radius

The orientation is the normal and x-axis rather than yaw/pitch/roll angles, which wrap
around; decoding orthonormalises them. A loop's start is its last curve's end (loops
are closed). `Standardiser` holds a per-category mean and std per (command, column).
"""

from dataclasses import dataclass

import numpy as np

from freecad_img2cad import frames, program

COMMANDS = ("pad", "ext", "sol", "line", "arc", "circle")
PAD, EXT, SOL, LINE, ARC, CIRCLE = range(len(COMMANDS))
ARGS = 11
_USED = {PAD: 0, EXT: 10, SOL: 0, LINE: 2, ARC: 3, CIRCLE: 3}  # ext: distance2 only when two_sided
_CURVE_COMMAND = {"L": LINE, "A": ARC, "R": CIRCLE}
MIN_STD = 1e-3
MAX_INSTANCE = 63  # instance numbers above this share one position code


@dataclass(frozen=True)
class Template:
    """The rows of a structure: command ids [P, R], prediction mask [P, R, ARGS], label ids [P]."""

    commands: np.ndarray
    mask: np.ndarray
    labels: np.ndarray
    instances: np.ndarray


def template(struct, category=None):
    """Rows, masks and label ids of a Structure (no numbers)."""
    category = category or struct.category
    vocabulary = program.VOCABULARY[category]
    rows = [_part_rows(p) for p in struct.parts]
    n_rows = max(len(r) for r in rows)
    commands = np.zeros((len(rows), n_rows), dtype=np.int64)
    mask = np.zeros((len(rows), n_rows, ARGS), dtype=bool)
    for i, part_rows in enumerate(rows):
        for j, (command, used) in enumerate(part_rows):
            commands[i, j] = command
            mask[i, j, :used] = True
    labels = np.array([vocabulary.index(p.label) for p in struct.parts], dtype=np.int64)
    instances = np.array([min(p.instance, MAX_INSTANCE) for p in struct.parts], dtype=np.int64)
    return Template(commands, mask, labels, instances)


def _part_rows(part):
    rows = []
    for ext in part.extrusions:
        rows.append((EXT, ARGS if ext.extent == "two_sided" else _USED[EXT]))
        for loop in ext.loops:
            rows.append((SOL, 0))
            rows.extend((_CURVE_COMMAND[c], _USED[_CURVE_COMMAND[c]]) for c in loop)
    return rows


def encode(prog):
    """The numbers of a program as rows [P, R, ARGS] (float64, millimetres; unused columns 0),
    laid out like `template(structure_of(prog))`."""
    rows = [_encode_part(p) for p in prog.parts]
    n_rows = max(len(r) for r in rows)
    values = np.zeros((len(rows), n_rows, ARGS))
    for i, part_rows in enumerate(rows):
        for j, row in enumerate(part_rows):
            values[i, j, :len(row)] = row
    return values


def _encode_part(part):
    rows = []
    for ext in part.extrusions:
        m = ext.plane.matrix
        distance2 = [ext.extent.distance2] if ext.extent.type == "two_sided" else []
        rows.append(list(ext.plane.origin) + list(frames.column(m, 2)) + list(frames.column(m, 0))
                    + [ext.extent.distance] + distance2)
        for loop in ext.profile.loops:
            rows.append([])
            for c in loop.curves:
                if isinstance(c, program.Circle):
                    rows.append([c.center[0], c.center[1], c.radius])
                elif isinstance(c, program.Arc):
                    rows.append([c.end[0], c.end[1], c.sweep])
                else:
                    rows.append([c.end[0], c.end[1]])
    return rows


def decode(struct, values, category=None, symmetry=None):
    """A Program from a structure and rows of numbers (millimetres) laid out like its template.

    Distances and radii are made positive; sweeps keep their sign. The program is not
    validated here (see program.validate); `symmetry` defaults to the structure's type
    with a plane or axis through the origin (vertical axis, left-right plane)."""
    values = np.asarray(values, dtype=np.float64)
    parts = []
    for i, ps in enumerate(struct.parts):
        it = iter(values[i])
        extrusions = []
        for es in ps.extrusions:
            row = next(it)
            loops = []
            for letters in es.loops:
                next(it)  # the sol row
                loops.append(_decode_loop(letters, [next(it) for _ in letters]))
            extrusions.append(program.Extrusion(_plane(row), program.Profile(loops[0], tuple(loops[1:])),
                                                _extent(es.extent, row), es.operation))
        parts.append(program.Part(ps.label, ps.instance, tuple(extrusions)))
    if symmetry is None:
        symmetry = default_symmetry(struct)
    return program.Program(category or struct.category, tuple(parts), symmetry)


def default_symmetry(struct, origin=(0.0, 0.0, 0.0)):
    if struct.symmetry == "reflection":
        return program.Symmetry("reflection", tuple(origin), (1.0, 0.0, 0.0))
    if struct.symmetry == "rotational":
        return program.Symmetry("rotational", tuple(origin), (0.0, 0.0, 1.0), struct.order)
    return program.Symmetry()


def _f(v):
    return float(round(float(v), 6))


def _decode_loop(letters, rows):
    if letters == ("R",):
        r = rows[0]
        return program.Loop(None, (program.Circle((_f(r[0]), _f(r[1])), _f(max(abs(r[2]), program.MIN_LENGTH))),))
    curves = []
    for letter, r in zip(letters, rows):
        end = (_f(r[0]), _f(r[1]))
        curves.append(program.Arc(end, _f(r[2])) if letter == "A" else program.Line(end))
    return program.Loop(curves[-1].end, tuple(curves))


def _plane(row):
    normal = np.asarray(row[3:6])
    if np.linalg.norm(normal) < 1e-9:
        normal = np.array([0.0, 0.0, 1.0])
    normal = normal / np.linalg.norm(normal)
    x = np.asarray(row[6:9]) - normal * float(np.dot(row[6:9], normal))
    if np.linalg.norm(x) < 1e-6:  # x-axis parallel to the normal: any perpendicular will do
        x = np.cross(normal, [0.0, 0.0, 1.0] if abs(normal[2]) < 0.9 else [1.0, 0.0, 0.0])
    x = x / np.linalg.norm(x)
    y = np.cross(normal, x)
    rotation = frames.matrix_ypr(frames.from_columns(tuple(x), tuple(y), tuple(normal)))
    return program.Plane(tuple(_f(v) for v in row[0:3]), rotation)


def _extent(kind, row):
    distance = _f(max(abs(row[9]), program.MIN_LENGTH))
    distance2 = _f(max(abs(row[10]), program.MIN_LENGTH)) if kind == "two_sided" else 0.0
    return program.Extent(kind, distance, distance2)


class Standardiser:
    """Per (command, column) mean and std, fitted on training rows; masked columns stay 0."""

    def __init__(self, mean, std):
        self.mean = np.asarray(mean, dtype=np.float64)
        self.std = np.asarray(std, dtype=np.float64)
        if self.mean.shape != (len(COMMANDS), ARGS) or self.std.shape != self.mean.shape:
            raise ValueError("standardisation tables must be %d x %d" % (len(COMMANDS), ARGS))

    @classmethod
    def fit(cls, pairs):
        """From (template, values) pairs of the training split."""
        total = np.zeros((len(COMMANDS), ARGS))
        square = np.zeros_like(total)
        count = np.zeros_like(total)
        for t, v in pairs:
            for c in range(len(COMMANDS)):
                rows = t.commands == c
                m = t.mask[rows]
                x = np.where(m, v[rows], 0.0)
                total[c] += x.sum(0)
                square[c] += (x * x).sum(0)
                count[c] += m.sum(0)
        n = np.maximum(count, 1)
        mean = total / n
        std = np.sqrt(np.maximum(square / n - mean * mean, 0.0))
        return cls(np.where(count > 0, mean, 0.0), np.where(count > 1, np.maximum(std, MIN_STD), 1.0))

    def forward(self, t, values):
        out = (values - self.mean[t.commands]) / self.std[t.commands]
        return np.where(t.mask, out, 0.0).astype(np.float32)

    def inverse(self, t, standardised):
        out = np.asarray(standardised, dtype=np.float64) * self.std[t.commands] + self.mean[t.commands]
        return np.where(t.mask, out, 0.0)

    def to_dict(self):
        return {"mean": self.mean.round(6).tolist(), "std": self.std.round(6).tolist()}

    @classmethod
    def from_dict(cls, d):
        return cls(d["mean"], d["std"])


def attribute_paths(struct):
    """For every (part, row, column) with a predicted number, its program path, e.g.
    'parts[2].extrusions[0].plane.origin[1]'; same keys as the uncertainty metadata."""
    out = {}
    for i, ps in enumerate(struct.parts):
        j = 0
        for k, es in enumerate(ps.extrusions):
            base = "parts[%d].extrusions[%d]" % (i, k)
            names = (["plane.origin[%d]" % a for a in range(3)] + ["plane.normal[%d]" % a for a in range(3)]
                     + ["plane.x_axis[%d]" % a for a in range(3)] + ["extent.distance", "extent.distance2"])
            for col in range(ARGS if es.extent == "two_sided" else _USED[EXT]):
                out[(i, j, col)] = "%s.%s" % (base, names[col])
            j += 1
            for li, letters in enumerate(es.loops):
                j += 1
                lpath = "%s.profile.%s" % (base, "outer" if li == 0 else "holes[%d]" % (li - 1))
                for ci, letter in enumerate(letters):
                    cpath = "%s.curves[%d]" % (lpath, ci)
                    names = {"L": ("end[0]", "end[1]"), "A": ("end[0]", "end[1]", "sweep"),
                             "R": ("center[0]", "center[1]", "radius")}[letter]
                    for col, name in enumerate(names):
                        out[(i, j, col)] = "%s.%s" % (cpath, name)
                    j += 1
    return out

