"""Regularise a predicted program before it is built, so a photo's model gets the structure
of the examples: copies that `parameters.plan` links, round numbers, parts that touch.

Standard library only (the FreeCAD side may not import numpy); the inference pipeline runs
`regularise` on every program it returns, and the fit's contact repair reads the same copy
links (`copy_links`, `follows`). Three steps, each one undone for a part it would make invalid:

1. snap: a part's numbers go to 0.1 mm and 0.1 degrees (an angle to a right angle when that is
   near enough) while no corner of the part moves more than SNAP_MOVE mm;
2. copies: a part that is within COPY_SHARE of the object's size of an image of its label's
   first instance (mirrored, shifted or turned, as `parameters.links` finds them) becomes that
   image exactly, its turn rounded to a share of the full circle among the label's parts;
3. gaps: a piece of parts that touches neither the floor nor the rest (a top floating over its
   legs, an arm beside the seat) moves rigidly onto the nearest part it faces along an axis,
   when the gap is at most GAP_SHARE of the object's size; its parts' copies move with it.
"""

import ast
import dataclasses
import math

from . import attachments, parameters, program

COPY_SHARE = 0.01  # of the object's largest side: a copy this close to an image of its first instance is one
SNAP_MM = 0.1
SNAP_DEG = 0.1
RIGHT_ANGLE = 90.0
SNAP_MOVE = 0.5  # mm: snapping may move a part's corners this far at most
GAP_SHARE = 0.08  # of the object's largest side: gaps up to this close
TOUCH = attachments.TOLERANCE  # mm: boxes this close touch
ANGLE_KEYS = ("yaw", "pitch", "roll", "sweep")


def regularise(prog):
    """(program, counts): `prog` regularised (see the module docstring), and how many copies were
    made exact, values snapped and gaps closed. An already regular program comes back equal."""
    # Snapping is kept only where it keeps every link: a snapped value can break a formula that
    # the unsnapped numbers still satisfy (seen on storage furniture).
    tried = [(exact_copies(snapped), values) for snapped, values in ((prog, 0), snap_values(prog))]
    (exact, copies), values = max(tried, key=lambda t: (_formula_count(t[0][0]), t[1]))
    closed, gaps = close_gaps(exact)
    return closed, {"copies": copies, "values": values, "gaps": gaps}


def _formula_count(prog):
    """How many cells of `prog`'s spreadsheet plan are formulas (links, contacts, named dimensions)."""
    return sum(1 for part in parameters.plan(prog).parts for cell in part.cells if cell.formula)


def size_of(prog):
    lo, hi = program.bounding_box(prog)
    return max(max(h - l for l, h in zip(lo, hi)), program.MIN_LENGTH)


# ----------------------------------------------------------------------------- cells and links


def copy_links(prog, tol=parameters.LINK_TOL):
    """(links, plan): `parameters.links` of `prog` at `tol` (part index -> Link) over the cells of
    `parameters.plan`, whose parts give each cell's alias, value and program paths."""
    planned = parameters.plan(prog)
    cells = {i: (p.sheet, p.extrusions) for i, p in enumerate(planned.parts)}
    return parameters.links(prog, cells, tol), planned


def follows(link):
    """copy alias -> (master alias, sign) for the link's formulas that follow one master cell
    (a turned copy's origin x and y read two, and are left out)."""
    out = {}
    for alias, formula in link.formulas.items():
        tree = _tree(formula)
        refs = _references(tree)
        if len(refs) == 1:
            ref = refs.pop()
            sign = _value(tree, _Values({ref: 1.0})) - _value(tree, _Values({ref: 0.0}))
            out[alias] = (ref.split(".", 1)[1], round(sign))
    return out


def _tree(formula):
    return ast.parse(formula.lstrip("="), mode="eval").body


def _references(node):
    """The "Sheet.alias" cells a formula reads (a bare name is the copy's own turn cell)."""
    return {"%s.%s" % (n.value.id, n.attr) for n in ast.walk(node) if isinstance(n, ast.Attribute)}


class _Values(dict):
    """Cell values by reference; a cell not given reads 0 (so `follows` can take derivatives)."""

    def __missing__(self, key):
        return 0.0


_FUNCTIONS = {"cos": lambda deg: math.cos(math.radians(deg)), "sin": lambda deg: math.sin(math.radians(deg))}
_OPERATORS = {ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b, ast.Mult: lambda a, b: a * b,
              ast.Div: lambda a, b: a / b}


def _value(node, values):
    """The number a link formula (as `parameters` writes them) gives for these cell values."""
    if isinstance(node, ast.Constant):
        return float(node.value)
    if isinstance(node, ast.Attribute):
        return values["%s.%s" % (node.value.id, node.attr)]
    if isinstance(node, ast.Name):
        return values[node.id]
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        return (-1 if isinstance(node.op, ast.USub) else 1) * _value(node.operand, values)
    if isinstance(node, ast.BinOp) and type(node.op) in _OPERATORS:
        return _OPERATORS[type(node.op)](_value(node.left, values), _value(node.right, values))
    if isinstance(node, ast.Call) and node.func.id in _FUNCTIONS and len(node.args) == 1:
        return _FUNCTIONS[node.func.id](_value(node.args[0], values))
    raise ValueError("not a link formula: %s" % ast.dump(node))


def _is_angle(alias):
    return alias.rsplit("_", 1)[-1] in ANGLE_KEYS


def _program_cells(planned):
    """[(part index, Cell)] of every cell that holds a program number."""
    return [(i, c) for i, p in enumerate(planned.parts) for c in p.cells if c.paths]


def _with_values(prog, values):
    """`prog` with new numbers: (part index, Cell) -> value, written along each cell's paths."""
    data = program.to_dict(prog)
    for (_, cell), value in values.items():
        for path in cell.paths:
            parameters.assign(data, path, value)
    return _keep_extras(program.from_dict(data), prog)


def _keep_extras(new, old):
    return program.Program(new.category, new.parts, new.symmetry, dict(old.metadata), old.attachments)


# ----------------------------------------------------------------------------- 1. snap


def snap_values(prog):
    """(program, count): the numbers of every part that is not already an exact copy rounded
    (see `_snapped`), part by part, keeping a part as it was where rounding moves it too far."""
    strict, planned = copy_links(prog)
    by_part = {}
    for i, cell in _program_cells(planned):
        if i not in strict:
            by_part.setdefault(i, []).append(cell)
    values = {}
    for i, cells in by_part.items():
        values.update(_snapped_part(prog, i, cells))
    changed = {key: v for key, v in values.items() if v != key[1].value}
    return (_with_values(prog, changed) if changed else prog), len(changed)


def _snapped_part(prog, i, cells):
    """(i, Cell) -> value: part i's numbers rounded, each coarsest first, while the part stays valid
    and within SNAP_MOVE of where it was."""
    original = _part_program(prog, i, {})
    chosen = {}
    for cell in cells:
        for candidate in _roundings(cell):
            trial = dict(chosen)
            trial[cell] = candidate
            moved = _part_program(prog, i, trial)
            if moved is not None and _corner_move(original, moved) <= SNAP_MOVE:
                chosen = trial
                break
    return {(i, cell): value for cell, value in chosen.items()}


def _roundings(cell):
    """The snapped values to try for a cell, coarsest first."""
    steps = (RIGHT_ANGLE, SNAP_DEG) if _is_angle(cell.alias) else (SNAP_MM,)
    return [round(round(cell.value / step) * step, 6) for step in steps]


def _part_program(prog, i, values):
    """A one-part program of part i with these cell values (Cell -> value), or None when invalid."""
    data = program.to_dict(prog)
    data["parts"] = [data["parts"][i]]
    prefix = "parts[%d]" % i
    for cell, value in values.items():
        for path in cell.paths:
            parameters.assign(data, "parts[0]" + path[len(prefix):], value)
    data["attachments"] = []
    try:
        return program.from_dict(data)
    except program.ProgramError:
        return None


def _corner_move(a, b):
    """The farthest any corner of the one-part programs' extrusions moves from a to b."""
    return max(math.dist(p, q) for ea, eb in zip(a.parts[0].extrusions, b.parts[0].extrusions)
               for p, q in zip(program.extrusion_corners(ea), program.extrusion_corners(eb)))


# ----------------------------------------------------------------------------- 2. exact copies


def exact_copies(prog):
    """(program, count): every near-copy made the exact image of its first instance (see `_images`)."""
    size = size_of(prog)
    unit = _in_units(prog, 1.0 / size)
    strict, _ = copy_links(unit)
    loose, planned = copy_links(unit, COPY_SHARE)
    values = {}
    for i, link in sorted(loose.items()):
        if i not in strict or strict[i].master != link.master:  # exact already, but of a copy snapping left
            values.update(_images(unit, planned, i, link))
    if not values:
        return prog, 0
    scaled = {key: v if _is_angle(key[1].alias) else v * size for key, v in values.items()}
    exact = _with_values(prog, scaled)
    try:
        program.validate(exact)
    except program.ProgramError:
        return prog, 0
    return exact, len({i for i, _ in values})


def _in_units(prog, factor):
    """`prog` with its lengths times `factor`, unvalidated (its tiny features may be under
    MIN_LENGTH): so that the links' tolerance, relative to max(1, value), is a share of the size."""
    def point(p):
        return tuple(v * factor for v in p)

    def extrusion(e):
        loops = [lp.mapped(point, lambda r: r * factor) for lp in e.profile.loops]
        return dataclasses.replace(
            e, plane=program.Plane(point(e.plane.origin), e.plane.rotation),
            profile=program.Profile(loops[0], tuple(loops[1:])),
            extent=dataclasses.replace(e.extent, distance=e.extent.distance * factor,
                                       distance2=e.extent.distance2 * factor))

    parts = tuple(dataclasses.replace(p, extrusions=tuple(extrusion(e) for e in p.extrusions)) for p in prog.parts)
    symmetry = dataclasses.replace(prog.symmetry, origin=point(prog.symmetry.origin))
    return program.Program(prog.category, parts, symmetry, dict(prog.metadata))


def _images(prog, planned, i, link):
    """(i, Cell) -> value: copy i as the exact image of its first instance:
    each linked cell its formula's value, an origin the link leaves free (a shifted copy's) the
    first instance's plus the shift of the first extrusion, a turn rounded by `_round_turn`."""
    master, copy = planned.parts[link.master], planned.parts[i]
    values = _Values({"%s.%s" % (master.sheet, c.alias): c.value for c in master.cells})
    if link.turn is not None:
        values["%s_turn" % prog.parts[i].name] = _round_turn(prog, i, link)
    cells = {c.alias: c for c in copy.cells if c.paths}
    mcells = {c.alias: c for c in master.cells if c.paths}
    out = {(i, cells[a]): _value(_tree(f), values) for a, f in link.formulas.items()}
    for key in ("ox", "oy", "oz"):
        first = copy.extrusions[0].aliases[key]
        if first in link.formulas:
            continue
        shift = cells[first].value - mcells[master.extrusions[0].aliases[key]].value
        for me, ce in zip(master.extrusions[1:], copy.extrusions[1:]):
            out[(i, cells[ce.aliases[key]])] = mcells[me.aliases[key]].value + shift
    return out


def _round_turn(prog, i, link):
    """The link's turn, moved to the nearest multiple of 360 / (parts of the label) when that moves
    the copy's corner farthest from its turn axis less than COPY_SHARE (the parts are of unit size here)."""
    count = sum(p.label == prog.parts[i].label for p in prog.parts)
    step = 360.0 / count
    nearest = round(link.turn / step) * step
    cx, cy = link.centre
    reach = max(math.hypot(c[0] - cx, c[1] - cy)
                for e in prog.parts[i].extrusions for c in program.extrusion_corners(e))
    return nearest if math.radians(abs(nearest - link.turn)) * reach <= COPY_SHARE else link.turn


# ----------------------------------------------------------------------------- 3. gaps


def close_gaps(prog):
    """(program, count): pieces apart from the floor's piece moved onto it while one is near enough."""
    limit = GAP_SHARE * size_of(prog)
    closed = 0
    while True:
        moved = _close_one(prog, limit)
        if moved is None:
            return prog, closed
        prog, closed = moved, closed + 1


def pieces(prog):
    """[set of part indices] of the parts that touch (boxes of their extrusions within TOUCH mm),
    the floor's piece first (as part index -1), else the largest."""
    boxes = [_boxes(p) for p in prog.parts]
    n = len(prog.parts)
    group = list(range(n + 1))  # n: the floor

    def root(k):
        while group[k] != k:
            group[k] = group[group[k]]
            k = group[k]
        return k

    for a in range(n):
        if any(abs(b.lo[2]) <= TOUCH for b in boxes[a]):
            group[root(a)] = root(n)
        for b in range(a + 1, n):
            if _touch(boxes[a], boxes[b]):
                group[root(a)] = root(b)
    found = {}
    for k in range(n + 1):
        found.setdefault(root(k), set()).add(-1 if k == n else k)
    return sorted(found.values(), key=lambda s: (-1 not in s, -len(s)))


def floating(prog):
    """Names of the parts outside the main piece (`pieces`): they touch nothing that holds them."""
    return [prog.parts[i].name for piece in pieces(prog)[1:] for i in sorted(piece)]


def _boxes(part):
    return [attachments.part_box(program.Part(part.label, part.instance, (e,)))
            for e in part.extrusions if e.operation != "cut"]


def _touch(a, b):
    return any(x.touches(y, TOUCH) for x in a for y in b)


def _close_one(prog, limit):
    """The program with the nearest loose piece moved onto the main one, or None when none is near."""
    found = pieces(prog)
    if len(found) < 2:
        return None
    main = found[0]
    moves = sorted((m for piece in found[1:] for m in _moves(prog, piece, main)), key=lambda m: m[0])
    for gap, piece, shift in moves:
        if gap > limit:
            break
        moved = _moved(prog, piece, shift)
        if moved is not None and len(pieces(moved)) < len(found):
            return moved
    return None


def _moves(prog, piece, main):
    """[(gap, piece, shift)]: moves along one axis that bring a box of `piece` against one of `main`
    (the floor included) it faces across that axis."""
    boxes = [b for i in piece for b in _boxes(prog.parts[i])]
    targets = [b for i in main if i >= 0 for b in _boxes(prog.parts[i])]
    if -1 in main:
        targets.append(attachments.Box((-math.inf, -math.inf, -math.inf), (math.inf, math.inf, 0.0)))
    out = []
    for a in boxes:
        for b in targets:
            for axis in range(3):
                if all(a.gap(b, k) < -TOUCH for k in range(3) if k != axis) and a.gap(b, axis) > TOUCH:
                    side = 1 if b.lo[axis] >= a.hi[axis] else -1
                    shift = [0.0, 0.0, 0.0]
                    shift[axis] = side * a.gap(b, axis)
                    out.append((a.gap(b, axis), frozenset(piece), tuple(shift)))
    return out


def _moved(prog, piece, shift):
    """`prog` with the piece's parts moved by `shift`, and every copy or first instance linked to
    them by the image of that move; None when the move asks different things of a first instance."""
    links, _ = copy_links(prog)
    master_shift = {}
    for i in piece:
        link = links.get(i)
        m, first = (i, shift) if link is None else (link.master, _image_shift(link, shift, inverse=True))
        if m in master_shift and math.dist(master_shift[m], first) > 1e-9:
            return None
        master_shift[m] = first
    shifts = {}
    for i, part in enumerate(prog.parts):
        link = links.get(i)
        if i in master_shift:
            shifts[i] = master_shift[i]
        elif link is not None and link.master in master_shift:
            shifts[i] = _image_shift(link, master_shift[link.master])
    parts = tuple(_translated(p, shifts[i]) if i in shifts else p for i, p in enumerate(prog.parts))
    return program.Program(prog.category, parts, prog.symmetry, dict(prog.metadata), prog.attachments)


def _image_shift(link, shift, inverse=False):
    """The move of a copy when its first instance moves by `shift` (inverse: the other way round)."""
    if link.turn is None:
        return tuple(s * v for s, v in zip(link.signs, shift))
    turn = math.radians(-link.turn if inverse else link.turn)
    c, s = math.cos(turn), math.sin(turn)
    return (shift[0] * c - shift[1] * s, shift[0] * s + shift[1] * c, shift[2])


def _translated(part, shift):
    return program.Part(part.label, part.instance, tuple(
        program.Extrusion(program.Plane(tuple(o + s for o, s in zip(e.plane.origin, shift)), e.plane.rotation),
                          e.profile, e.extent, e.operation) for e in part.extrusions))
