"""Symmetry guidance: a differentiable signed distance of the program's real solids, and the
reflection / rotation losses that pull the sampler's estimate towards the symmetry the
structure names.

The signed distance is exact in kind, not a proxy: every extrusion of every part, its real
loops (lines, arcs sampled along their true circle, circles exactly), its holes, its extent
(one-sided, symmetric, two-sided) along its own plane; joins are unions, cuts subtract from
their own part only, the object is the union of the parts. The sign of a 2-D loop distance
comes from a crossing-number test (no gradient needed there); its magnitude carries the
gradient to every number. It is one set of tensor operations over all parts, loops and
curves at once: `_Plan` turns the structure into index tables once, so a call has no
per-curve Python loop.

The symmetry plane or axis is estimated from the current estimate, never fixed and never
read from ground truth: it passes through the centre of the estimate's box, and a mirror
plane's normal is the candidate (the box's two horizontal axes) under which the estimate is
already most symmetric. Programs live in their object frame, floor at z = 0, whose box axes
are the furniture's own; adding the diagonals let a rough estimate pick them (11 of 21
mirror-symmetric chairs of the val split) and SymChamfer got worse (0.170 -> 0.188). A
rotation that keeps an object standing on its floor turns about the vertical, so that is
the axis (through the box centre); letting the estimate choose among the three box axes
picked a horizontal one for 12 of 31 rotational val chairs and tables. Rotational order
comes from the structure.

Guidance is one gradient per guided step with a closed-form (Polyak) step length: the move
that would take the linearised loss a fraction of the way to zero, each number's move capped,
so numbers the loss does not depend on do not move at all.
"""

import math

import torch

from . import encoding

ARC_POINTS = 8  # segments per arc in the distance
CIRCLE_WALL_POINTS = 8  # wall points per circle for the query points
QUERY_POINTS = 256
REFLECTION_NORMALS = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0))  # the box's horizontal axes
ROTATION_AXES = ((0.0, 0.0, 1.0),)  # the floor's normal
START_SIGMA = 0.1  # guide only the last steps (5 of 32), where the estimate has a shape
RATE = 0.1  # share of the linearised loss one guided step removes. Val chairs / tables (full weights of
# 2026-12-16 late), CD / SymChamfer: unguided 0.1422 / 0.0959, 0.2095 / 0.1428; the previous setting
# (σ ≤ 0.2, rate 0.5) chairs 0.1475 / 0.0813; σ ≤ 0.1 at rate 0.25 0.1421 / 0.0837, 0.2131 / 0.1315;
# σ ≤ 0.1 at rate 0.1 0.1422 / 0.0869, 0.2064 / 0.1329: the symmetry gain without the CD cost
MAX_MOVE = 0.3  # most a guided step moves one number, in standardised units
FINAL_ITERATIONS = 4  # guided steps of a call at σ = 0: the regression head's only call
MOVED_COLUMNS = (0, 1, 2, 9, 10)  # of ext rows: origin and distances (see Guide)
EXTENTS = ("one_sided", "symmetric", "two_sided")
JOIN, CUT = 1, 2  # operation codes in the part tables (0: padding)
FAR = 1e9


def _padded(lists):
    """Rows of unequal length as a long tensor [len, longest] (0-padded) and its validity mask."""
    width = max([len(r) for r in lists] + [1])
    index = torch.zeros((len(lists), width), dtype=torch.long)
    valid = torch.zeros((len(lists), width), dtype=torch.bool)
    for k, r in enumerate(lists):
        index[k, :len(r)] = torch.tensor(r, dtype=torch.long)
        valid[k, :len(r)] = True
    return index, valid


class _Plan:
    """Index tables of where each extrusion, loop and curve of a structure sits in its rows."""

    def __init__(self, struct):
        ext_cells, extents, part_exts, loops = [], [], [], []
        for i, ps in enumerate(struct.parts):
            row, mine = 0, []
            for es in ps.extrusions:
                e = len(ext_cells)
                ext_cells.append((i, row))
                extents.append(EXTENTS.index(es.extent))
                mine.append((e, CUT if es.operation == "cut" else JOIN))
                row += 1
                for k, letters in enumerate(es.loops):
                    loops.append((e, k > 0, letters, i, list(range(row + 1, row + 1 + len(letters)))))
                    row += 1 + len(letters)
            part_exts.append(mine)
        self.ext_part = torch.tensor([c[0] for c in ext_cells])
        self.ext_row = torch.tensor([c[1] for c in ext_cells])
        self.extent = torch.tensor(extents)
        self.part_ext, valid = _padded([[e for e, _ in m] for m in part_exts])
        self.part_op = torch.where(valid, _padded([[op for _, op in m] for m in part_exts])[0], 0)
        self._loops(loops)

    def _loops(self, loops):
        line_cells, arc_cells, polygons, circles = [], [], [], []
        for e, hole, letters, part, rows in loops:
            if letters == ("R",):
                circles.append((e, hole, part, rows[0]))
                continue
            vertices = []
            for k, (letter, row) in enumerate(zip(letters, rows)):
                if letter == "A":  # its points follow the end of the curve before it (the loop is closed)
                    start = len(arc_cells) * ARC_POINTS
                    arc_cells.append((part, row, rows[k - 1]))
                    vertices.extend(("arc", start + m) for m in range(ARC_POINTS))
                else:
                    vertices.append(("line", len(line_cells)))
                    line_cells.append((part, row))
            polygons.append((e, hole, vertices))
        n_lines = len(line_cells)
        flat = [[v + n_lines if kind == "arc" else v for kind, v in p[2]] for p in polygons]
        self.line_part = torch.tensor([c[0] for c in line_cells], dtype=torch.long)
        self.line_row = torch.tensor([c[1] for c in line_cells], dtype=torch.long)
        self.arc_part = torch.tensor([c[0] for c in arc_cells], dtype=torch.long)
        self.arc_row = torch.tensor([c[1] for c in arc_cells], dtype=torch.long)
        self.arc_start_row = torch.tensor([c[2] for c in arc_cells], dtype=torch.long)
        self.segment_start = torch.tensor([v for p in flat for v in p], dtype=torch.long)  # into the vertex table
        self.segment_end = torch.tensor([v for p in flat for v in p[1:] + p[:1]], dtype=torch.long)
        self.segment_polygon = torch.tensor([k for k, p in enumerate(flat) for _ in p], dtype=torch.long)
        self.polygon_ext = torch.tensor([p[0] for p in polygons], dtype=torch.long)
        self.segment_ext = self.polygon_ext[self.segment_polygon]
        self.circle_part = torch.tensor([c[2] for c in circles], dtype=torch.long)
        self.circle_row = torch.tensor([c[3] for c in circles], dtype=torch.long)
        self.circle_ext = torch.tensor([c[0] for c in circles], dtype=torch.long)
        # loops in the order polygons then circles; each extrusion's loops, and the sign outer +1 / hole -1
        owners = [(p[0], p[1]) for p in polygons] + [(c[0], c[1]) for c in circles]
        self.loop_sign = torch.tensor([-1.0 if hole else 1.0 for _, hole in owners])
        n_ext = len(self.ext_part)
        self.ext_loops, self.ext_loops_valid = _padded([[k for k, (e, _) in enumerate(owners) if e == x]
                                                        for x in range(n_ext)])
        walls = [(v, p[0]) for p, f in zip(polygons, flat) if not p[1] for v in f]
        self.wall_vertex = torch.tensor([v for v, _ in walls], dtype=torch.long)
        self.wall_vertex_ext = torch.tensor([e for _, e in walls], dtype=torch.long)
        self.wall_circle = torch.tensor([k for k, c in enumerate(circles) if not c[1]], dtype=torch.long)

    def ext_rows(self, values):
        return _cells(values, self.ext_part, self.ext_row)  # [n, E, ARGS]

    def vertices(self, values):
        """Every polygon vertex [n, lines + arcs·ARC_POINTS, 2]: line ends, then arc points."""
        ends = _cells(values, self.line_part, self.line_row)[..., 0:2]
        arc = _cells(values, self.arc_part, self.arc_row)
        start = _cells(values, self.arc_part, self.arc_start_row)[..., 0:2]
        points = _arc_points(start, arc[..., 0:2], arc[..., 2]).flatten(1, 2)
        return torch.cat([ends, points], dim=1)


def _cells(values, part, row):
    """values[:, part, row] for index tensors part, row: [n, len, ARGS] (index_select: a cheap backward)."""
    return values.flatten(1, 2).index_select(1, part * values.shape[2] + row)


def _frame(row):
    """Orthonormal (x, y, n) [..., 3] each from predicted ext rows [..., ARGS]."""
    n = torch.nn.functional.normalize(row[..., 3:6], dim=-1, eps=1e-6)
    x = row[..., 6:9] - (row[..., 6:9] * n).sum(-1, keepdim=True) * n
    x = torch.nn.functional.normalize(x, dim=-1, eps=1e-6)
    return x, torch.cross(n, x, dim=-1), n


def _arc_points(start, end, sweep_deg):
    """Points of arcs [..., 2] after their start, their end included: [..., ARC_POINTS, 2]."""
    chord = end - start
    length = chord.norm(dim=-1, keepdim=True).clamp(min=1e-6)
    half = torch.deg2rad(sweep_deg).unsqueeze(-1) / 2.0
    half = torch.where(half.abs() < 1e-3, torch.full_like(half, 1e-3), half)
    offset = (length / 2.0) / torch.tan(half)
    left = torch.stack([-chord[..., 1], chord[..., 0]], -1) / length
    centre = (start + end) / 2.0 + left * offset
    f = torch.arange(1, ARC_POINTS + 1, dtype=start.dtype, device=start.device) / ARC_POINTS
    angle = torch.deg2rad(sweep_deg)[..., None] * f  # [..., M]
    d = (start - centre)[..., None, :]
    c, s = torch.cos(angle), torch.sin(angle)
    return centre[..., None, :] + torch.stack([d[..., 0] * c - d[..., 1] * s, d[..., 0] * s + d[..., 1] * c], -1)


def _polygon_sdf(plan, u, v, values):
    """Signed distance [n, polygons, Q] of each polygon loop at its extrusion's sketch points
    (u, v) [n, E, Q]: the nearest of its segments, all segments of all loops in one tensor
    (components kept apart: reductions over a last dimension of 2 cost more than the arithmetic)."""
    verts = plan.vertices(values)
    a = verts.index_select(1, plan.segment_start)[..., None]  # [n, S, 2, 1]
    ab = verts.index_select(1, plan.segment_end)[..., None] - a
    ax, ay, abx, aby = a[:, :, 0], a[:, :, 1], ab[:, :, 0], ab[:, :, 1]  # [n, S, 1]
    px, py = u.index_select(1, plan.segment_ext), v.index_select(1, plan.segment_ext)  # [n, S, Q]
    apx, apy = px - ax, py - ay
    t = ((apx * abx + apy * aby) / (abx * abx + aby * aby).clamp(min=1e-12)).clamp(0.0, 1.0)
    dx, dy = apx - t * abx, apy - t * aby
    square = dx * dx + dy * dy
    n, _, q = square.shape
    index = plan.segment_polygon[None, :, None].expand_as(square)
    shape = (n, len(plan.polygon_ext), q)
    nearest = square.new_zeros(shape).scatter_reduce(1, index, square, "amin", include_self=False)
    with torch.no_grad():  # crossing number: inside when a ray to +u crosses an odd number of edges
        straddle = (ay > py) != (ay + aby > py)
        slope = abx / torch.where(aby.abs() < 1e-12, torch.full_like(aby, 1e-12), aby)
        crossing = straddle & (px < ax + apy * slope)
        inside = square.new_zeros(shape).index_add_(1, plan.segment_polygon, crossing.to(square.dtype)) % 2 == 1
    dist = torch.sqrt(nearest + 1e-12)
    return torch.where(inside, -dist, dist)


def _circle_sdf(plan, u, v, values):
    r = _cells(values, plan.circle_part, plan.circle_row)[..., None]  # [n, C, ARGS, 1]
    du = u.index_select(1, plan.circle_ext) - r[:, :, 0]
    dv = v.index_select(1, plan.circle_ext) - r[:, :, 1]
    return torch.sqrt(du * du + dv * dv + 1e-12) - r[:, :, 2].abs()


def _slabs(plan, rows):
    """(low, high) [n, E] of each extrusion along its normal."""
    d1 = rows[..., 9].abs()
    low = torch.where(plan.extent == 0, torch.zeros_like(d1), torch.where(plan.extent == 1, -d1, -rows[..., 10].abs()))
    return low, d1


def object_sdf(plan, values, points, shape=None):
    """Signed distance [n, Q] of the programs given by rows `values` [n, P, R, ARGS] (mm) at
    world points [n, Q, 3]. `shape`, when given, supplies the profiles and plane orientations
    instead of `values` (the guide passes them detached: it moves only origins and distances,
    and a backward through the loops' vertices would be wasted)."""
    shape = values if shape is None else shape
    rows = plan.ext_rows(values)
    x, y, n = _frame(plan.ext_rows(shape))  # [n, E, 3]
    origin = rows[..., 0:3]

    def along(axis):  # (p − origin) · axis for every extrusion and point: [n, E, Q]
        return torch.bmm(axis, points.transpose(1, 2)) - (origin * axis).sum(-1, keepdim=True)

    u, v, w = along(x), along(y), along(n)
    loops = torch.cat([_polygon_sdf(plan, u, v, shape), _circle_sdf(plan, u, v, shape)], dim=1)
    loops = loops * plan.loop_sign[None, :, None]  # holes subtract: max(outer, -hole)
    per_ext = loops.index_select(1, plan.ext_loops.flatten()).unflatten(1, plan.ext_loops.shape)
    profile = torch.where(plan.ext_loops_valid[None, :, :, None], per_ext, -FAR).max(dim=2).values
    low, high = _slabs(plan, rows)
    dw = torch.maximum(low[..., None] - w, w - high[..., None])
    outside = torch.sqrt(torch.relu(profile) ** 2 + torch.relu(dw) ** 2 + 1e-12)
    solid = outside + torch.clamp(torch.maximum(profile, dw), max=0.0)  # [n, E, Q]
    per_part = solid.index_select(1, plan.part_ext.flatten()).unflatten(1, plan.part_ext.shape)  # [n, P, X, Q]
    part = per_part[:, :, 0]
    for j in range(1, per_part.shape[2]):  # a part's extrusions in program order
        op = plan.part_op[None, :, j, None]
        d = per_part[:, :, j]
        part = torch.where(op == JOIN, torch.minimum(part, d), torch.where(op == CUT, torch.maximum(part, -d), part))
    return part.min(dim=1).values


def surface_points(plan, values, count, generator):
    """Points on the side walls of every extrusion (detached): outer-loop vertices at random heights."""
    with torch.no_grad():
        rows = plan.ext_rows(values)
        uv_poly = plan.vertices(values)[:, plan.wall_vertex]
        circle = _cells(values, plan.circle_part[plan.wall_circle], plan.circle_row[plan.wall_circle])
        a = torch.arange(CIRCLE_WALL_POINTS, dtype=values.dtype) * (2 * math.pi / CIRCLE_WALL_POINTS)
        ring = torch.stack([torch.cos(a), torch.sin(a)], -1)
        uv_circle = (circle[:, :, None, 0:2] + circle[:, :, None, 2:3].abs() * ring).flatten(1, 2)
        owner = torch.cat([plan.wall_vertex_ext, plan.circle_ext[plan.wall_circle].repeat_interleave(CIRCLE_WALL_POINTS)])
        uv = torch.cat([uv_poly, uv_circle], dim=1)
        r = rows[:, owner]
        x, y, n = _frame(r)
        low, high = _slabs(plan, rows)
        h = torch.rand(uv.shape[:2], generator=generator)
        w = low[:, owner] + (high - low)[:, owner] * h
        pts = r[..., 0:3] + uv[..., 0:1] * x + uv[..., 1:2] * y + w[..., None] * n
        pick = torch.randint(pts.shape[1], (count,), generator=generator)
        return pts[:, pick]


def _reflect(points, origin, normal):
    d = ((points - origin[:, None]) * normal[:, None]).sum(-1, keepdim=True)
    return points - 2.0 * d * normal[:, None]


def _rotate(points, origin, axis, angle):
    """Rodrigues rotation of points [n, Q, 3] about axis [n, 3] through origin [n, 3]."""
    p = points - origin[:, None]
    k = axis[:, None]
    c, s = math.cos(angle), math.sin(angle)
    return origin[:, None] + p * c + torch.cross(k.expand_as(p), p, dim=-1) * s + k * (k * p).sum(-1, keepdim=True) * (1 - c)


def images_of(points, kind, order, origin, vector):
    """The symmetric copies of query points: one mirror image, or order − 1 rotations."""
    if kind == "reflection":
        return [_reflect(points, origin, vector)]
    return [_rotate(points, origin, vector, 2.0 * math.pi * k / order) for k in range(1, order)]


class SymmetryLoss:
    """Mean |sdf(p) − sdf(T p)| / object size over query points and copies T."""

    def __init__(self, struct, seed=0):
        if struct.symmetry not in ("reflection", "rotational"):
            raise ValueError("symmetry guidance needs a reflection or rotational structure, got %r" % struct.symmetry)
        self.kind, self.order = struct.symmetry, struct.order
        self.plan = _Plan(struct)
        self.seed = seed
        self.candidates = torch.tensor(REFLECTION_NORMALS if self.kind == "reflection" else ROTATION_AXES)

    def queries(self, values):
        """Query points around the estimate (half on its walls, half in its box), its box centre and size."""
        gen = torch.Generator().manual_seed(self.seed)
        walls = surface_points(self.plan, values.detach(), QUERY_POINTS // 2, gen)
        lo, hi = walls.min(dim=1).values, walls.max(dim=1).values
        box = lo[:, None] + (hi - lo)[:, None] * torch.rand(walls.shape[0], QUERY_POINTS // 2, 3, generator=gen)
        size = (hi - lo).norm(dim=-1).clamp(min=1e-3)
        return torch.cat([walls, box], dim=1), (lo + hi) / 2.0, size

    def frame(self, values, queries=None):
        """(origin [n, 3], direction [n, 3]) of the plane or axis the estimate is closest to obeying
        (`queries`: those of `values`, when the caller has them already)."""
        with torch.no_grad():
            points, centre, _size = queries or self.queries(values)
            candidates = self.candidates.to(values.dtype)
            if len(candidates) == 1:
                return centre, candidates[0].expand_as(centre)
            copies = [q for c in candidates for q in images_of(points, self.kind, self.order, centre, c.expand_as(centre))]
            d = self._sdf_all(values, [points] + copies)
            per = len(copies) // len(candidates)
            gaps = torch.stack([(other - d[0]).abs().mean(-1) for other in d[1:]], 0)  # [candidates·per, n]
            best = gaps.view(len(candidates), per, -1).mean(1).argmin(0)
        return centre, candidates[best]

    def _sdf_all(self, values, point_sets, shape=None):
        """The signed distance at several point sets [n, Q, 3] in one pass."""
        d = object_sdf(self.plan, values, torch.cat(point_sets, dim=1), shape)
        return list(torch.split(d, [q.shape[1] for q in point_sets], dim=1))

    def _asymmetry(self, values, points, origin, vector, size, shape):
        d = self._sdf_all(values, [points] + images_of(points, self.kind, self.order, origin, vector), shape)
        return torch.stack([(other - d[0]).abs().mean(-1) for other in d[1:]], 0).mean(0) / size

    def __call__(self, values, origin=None, vector=None, shape=None, queries=None):
        """Per-sample loss [n] of rows `values` (mm, differentiable; `shape` as in object_sdf,
        `queries` as in frame)."""
        queries = queries or self.queries(values)
        if origin is None:
            origin, vector = self.frame(values, queries)
        points, _centre, size = queries
        return self._asymmetry(values, points, origin, vector, size, shape)


class Guide:
    """The sampler hook: a correction of the standardised estimate that lowers the symmetry loss,
    on a schedule: every step with σ <= START_SIGMA (every other step lost SymChamfer and OCC on
    the chair val split; four more steps on the finished sample changed nothing), and
    FINAL_ITERATIONS steps at σ = 0, where the one-shot regression head calls it. The plane or
    axis is estimated afresh at every guided step, from that step's estimate: kept from the
    first guided step, a wrong early choice is never undone (chair val split: SymChamfer 0.195
    kept, 0.188 afresh).

    It moves where each extrusion sits and how far it reaches (origin and distances), never a
    profile's curves or a plane's orientation: a loop moved by its own gradient crosses itself
    or gives OCCT an invalid face (chair val split: 5 of 40 samples lost instead of 1), while
    placement and extent carry most of what makes mirrored or rotated parts match."""

    def __init__(self, struct, template, standardiser, seed=0, start_sigma=START_SIGMA, rate=RATE,
                 max_move=MAX_MOVE, final_iterations=FINAL_ITERATIONS):
        self.loss = SymmetryLoss(struct, seed)
        self.mask = torch.from_numpy(template.mask)
        moved = torch.zeros(encoding.ARGS, dtype=torch.bool)
        moved[list(MOVED_COLUMNS)] = True
        self.movable = self.mask & (torch.from_numpy(template.commands) == encoding.EXT)[..., None] & moved
        self.mean = torch.from_numpy(standardiser.mean[template.commands]).float()
        self.std = torch.from_numpy(standardiser.std[template.commands]).float()
        self.start_sigma, self.rate, self.max_move = start_sigma, rate, max_move
        self.final_iterations = final_iterations
        self.calls = 0  # guided steps taken, for the log
        self.plane = None  # (origin, direction) of the last guided step

    def millimetres(self, standardised):
        return torch.where(self.mask, standardised * self.std + self.mean, torch.zeros_like(standardised))

    def __call__(self, estimate, sigma):
        """δ for the estimate at noise σ [n], or None off the schedule. At σ = 0 it takes
        `final_iterations` steps, each from where the last one led."""
        s = float(sigma.max())
        if s > self.start_sigma:
            return None
        base = estimate.detach()
        mm = self.millimetres(base)
        queries = self.loss.queries(mm)
        self.plane = self.loss.frame(mm, queries)
        moved = base
        for k in range(self.final_iterations if s == 0.0 else 1):
            moved = moved + self._step(moved, queries if k == 0 else None)
        self.calls += 1
        return moved - base

    def _step(self, z, queries):
        """One Polyak step: −rate · loss / |∇|² · ∇ over the movable numbers, each capped at max_move."""
        with torch.enable_grad():
            z = z.clone().requires_grad_(True)
            mm = self.millimetres(z)
            value = self.loss(mm, *self.plane, shape=mm.detach(), queries=queries)
            (grad,) = torch.autograd.grad(value.sum(), z)
        grad = torch.where(self.movable, grad, torch.zeros_like(grad))
        norm2 = (grad * grad).flatten(1).sum(-1).clamp(min=1e-12).view(-1, 1, 1, 1)
        return (-self.rate * value.detach().view(-1, 1, 1, 1) / norm2 * grad).clamp(-self.max_move, self.max_move)


def symmetry_of(struct, values):
    """The program Symmetry (origin, plane normal or axis) estimated from rows `values` [P, R, ARGS] (mm)."""
    from freecad_img2cad import program

    if struct.symmetry == "none":
        return program.Symmetry()
    origin, vector = SymmetryLoss(struct).frame(torch.as_tensor(values, dtype=torch.float32)[None])
    o = tuple(round(float(v), 6) for v in origin[0])
    d = tuple(float(v) for v in vector[0])
    if struct.symmetry == "reflection":
        return program.Symmetry("reflection", o, d)
    return program.Symmetry("rotational", o, d, struct.order)
