"""Symmetry guidance: a differentiable signed distance of the program's real solids, and the
reflection / rotation losses that pull the sampler's estimate towards the symmetry the
structure names.

The signed distance is exact in kind, not a proxy: every extrusion of every part, its real
loops (lines, arcs sampled along their true circle, circles exactly), its holes, its extent
(one-sided, symmetric, two-sided) along its own plane; joins are unions, cuts subtract from
their own part only, the object is the union of the parts. The sign of a 2-D loop distance
comes from a crossing-number test (no gradient needed there); its magnitude carries the
gradient to every number.

The symmetry plane or axis is estimated from the current estimate, never fixed and never
read from ground truth: it passes through the centre of the estimate's box, and its
direction is the candidate (horizontal directions for a plane; the three box axes for a
rotation axis) under which the estimate is already most symmetric. Rotational order comes
from the structure.
"""

import math

import torch

ARC_POINTS = 8  # segments per arc in the distance
QUERY_POINTS = 256
REFLECTION_NORMALS = tuple((math.cos(math.radians(a)), math.sin(math.radians(a)), 0.0) for a in (0, 45, 90, 135))
ROTATION_AXES = ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0))
START_SIGMA = 0.3  # guide only the last part of the trajectory (low noise), where the estimate has a shape
MAX_ITERATIONS = 2
STEP = 0.03  # Adam learning rate in standardised units


class _Plan:
    """Where each part's extrusions and loops sit in the rows of a structure."""

    def __init__(self, struct):
        self.parts = []
        for ps in struct.parts:
            row, exts = 0, []
            for es in ps.extrusions:
                ext_row, row, loops = row, row + 1, []
                for letters in es.loops:
                    loops.append((letters, list(range(row + 1, row + 1 + len(letters)))))
                    row += 1 + len(letters)
                exts.append((ext_row, es.extent, es.operation, loops))
            self.parts.append(exts)


def _frame(row):
    """Orthonormal (x, y, n) [n, 3] each from a predicted ext row [n, ARGS]."""
    n = torch.nn.functional.normalize(row[:, 3:6], dim=-1, eps=1e-6)
    x = row[:, 6:9] - (row[:, 6:9] * n).sum(-1, keepdim=True) * n
    x = torch.nn.functional.normalize(x, dim=-1, eps=1e-6)
    return x, torch.cross(n, x, dim=-1), n


def _arc_points(start, end, sweep_deg):
    """Points of an arc after its start, its end included: [n, ARC_POINTS, 2]."""
    chord = end - start
    length = chord.norm(dim=-1, keepdim=True).clamp(min=1e-6)
    half = torch.deg2rad(sweep_deg).unsqueeze(-1) / 2.0
    half = torch.where(half.abs() < 1e-3, torch.full_like(half, 1e-3), half)
    offset = (length / 2.0) / torch.tan(half)
    left = torch.stack([-chord[:, 1], chord[:, 0]], -1) / length
    centre = (start + end) / 2.0 + left * offset
    f = torch.arange(1, ARC_POINTS + 1, dtype=start.dtype, device=start.device) / ARC_POINTS
    angle = torch.deg2rad(sweep_deg)[:, None] * f[None]  # [n, M]
    d = (start - centre)[:, None]
    c, s = torch.cos(angle), torch.sin(angle)
    return centre[:, None] + torch.stack([d[..., 0] * c - d[..., 1] * s, d[..., 0] * s + d[..., 1] * c], -1)


def loop_vertices(letters, rows):
    """Closed polygon [n, V, 2] of a line/arc loop from its curve rows [n, ARGS] each."""
    pts, start = [], rows[-1][:, 0:2]
    for letter, r in zip(letters, rows):
        end = r[:, 0:2]
        pts.append(_arc_points(start, end, r[:, 2]) if letter == "A" else end[:, None])
        start = end
    return torch.cat(pts, dim=1)


def polygon_sdf(q, poly):
    """Signed distance of points q [n, Q, 2] to closed polygons [n, V, 2]; negative inside."""
    a = poly[:, None]  # [n, 1, V, 2]
    b = torch.roll(poly, -1, dims=1)[:, None]
    p = q[:, :, None]  # [n, Q, 1, 2]
    ab = b - a
    t = (((p - a) * ab).sum(-1) / (ab * ab).sum(-1).clamp(min=1e-12)).clamp(0.0, 1.0)
    dist = (p - a - t[..., None] * ab).norm(dim=-1).min(dim=-1).values
    with torch.no_grad():  # crossing number: inside when a ray to +u crosses an odd number of edges
        ay, by = a[..., 1], b[..., 1]
        py, px = p[..., 1], p[..., 0]
        straddle = (ay > py) != (by > py)
        x_cross = a[..., 0] + (py - ay) * ab[..., 0] / torch.where(ab[..., 1].abs() < 1e-12,
                                                                   torch.full_like(ab[..., 1], 1e-12), ab[..., 1])
        inside = ((straddle & (px < x_cross)).sum(-1) % 2) == 1
    return torch.where(inside, -dist, dist)


def loop_sdf(q, letters, rows):
    if letters == ("R",):
        r = rows[0]
        return (q - r[:, None, 0:2]).norm(dim=-1) - r[:, None, 2].abs()
    return polygon_sdf(q, loop_vertices(letters, rows))


def _slab(extent, row):
    d1 = row[:, 9].abs()
    if extent == "one_sided":
        return torch.zeros_like(d1), d1
    if extent == "symmetric":
        return -d1, d1
    return -row[:, 10].abs(), d1


def object_sdf(plan, values, points):
    """Signed distance [n, Q] of the programs given by rows `values` [n, P, R, ARGS] (mm) at
    world points [n, Q, 3]."""
    total = None
    for i, exts in enumerate(plan.parts):
        part = None
        for ext_row, extent, operation, loops in exts:
            row = values[:, i, ext_row]
            x, y, n = _frame(row)
            rel = points - row[:, None, 0:3]
            uv = torch.stack([(rel * x[:, None]).sum(-1), (rel * y[:, None]).sum(-1)], -1)
            w = (rel * n[:, None]).sum(-1)
            d2 = None
            for k, (letters, curve_rows) in enumerate(loops):
                d = loop_sdf(uv, letters, [values[:, i, r] for r in curve_rows])
                d2 = d if k == 0 else torch.maximum(d2, -d)
            lo, hi = _slab(extent, row)
            dw = torch.maximum(lo[:, None] - w, w - hi[:, None])
            outside = torch.sqrt(torch.relu(d2) ** 2 + torch.relu(dw) ** 2 + 1e-12)
            d3 = outside + torch.clamp(torch.maximum(d2, dw), max=0.0)
            if part is None:
                part = d3
            elif operation == "cut":
                part = torch.maximum(part, -d3)
            else:
                part = torch.minimum(part, d3)
        total = part if total is None else torch.minimum(total, part)
    return total


def surface_points(plan, values, count, generator):
    """Points on the side walls of every extrusion (detached): loop vertices at random heights."""
    out = []
    for i, exts in enumerate(plan.parts):
        for ext_row, extent, _op, loops in exts:
            row = values[:, i, ext_row]
            x, y, n = _frame(row)
            letters, curve_rows = loops[0]
            if letters == ("R",):
                r = values[:, i, curve_rows[0]]
                a = torch.linspace(0, 2 * math.pi, 9)[:-1]
                uv = r[:, None, 0:2] + r[:, None, 2:3].abs() * torch.stack([torch.cos(a), torch.sin(a)], -1)
            else:
                uv = loop_vertices(letters, [values[:, i, k] for k in curve_rows])
            lo, hi = _slab(extent, row)
            h = torch.rand(uv.shape[:2], generator=generator)
            w = lo[:, None] + (hi - lo)[:, None] * h
            out.append(row[:, None, 0:3] + uv[..., 0:1] * x[:, None] + uv[..., 1:2] * y[:, None] + w[..., None] * n[:, None])
    pts = torch.cat(out, dim=1).detach()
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

    def queries(self, values):
        """Query points around the estimate (half on its walls, half in its box), its box centre and size."""
        gen = torch.Generator().manual_seed(self.seed)
        walls = surface_points(self.plan, values.detach(), QUERY_POINTS // 2, gen)
        lo, hi = walls.min(dim=1).values, walls.max(dim=1).values
        box = lo[:, None] + (hi - lo)[:, None] * torch.rand(walls.shape[0], QUERY_POINTS // 2, 3, generator=gen)
        size = (hi - lo).norm(dim=-1).clamp(min=1e-3)
        return torch.cat([walls, box], dim=1), (lo + hi) / 2.0, size

    def frame(self, values):
        """(origin [n, 3], direction [n, 3]) of the plane or axis the estimate is closest to obeying."""
        with torch.no_grad():
            points, centre, size = self.queries(values)
            candidates = REFLECTION_NORMALS if self.kind == "reflection" else ROTATION_AXES
            copies = [images_of(points, self.kind, self.order, centre,
                                torch.tensor(c, dtype=values.dtype).expand_as(centre)) for c in candidates]
            d = self._sdf_all(values, [points] + [q for group in copies for q in group])
            per = len(copies[0])
            scores = torch.stack([(torch.stack(d[1 + k * per:1 + (k + 1) * per], 0) - d[0]).abs().mean(-1).mean(0)
                                  for k in range(len(candidates))], 0)
            best = scores.argmin(0)
            directions = torch.tensor(candidates, dtype=values.dtype)[best]
        return centre, directions

    def _sdf_all(self, values, point_sets):
        """The signed distance at several point sets [n, Q, 3] in one pass (one set of tensor ops)."""
        d = object_sdf(self.plan, values, torch.cat(point_sets, dim=1))
        return list(torch.split(d, [q.shape[1] for q in point_sets], dim=1))

    def _asymmetry(self, values, points, origin, vector, size):
        d = self._sdf_all(values, [points] + images_of(points, self.kind, self.order, origin, vector))
        return torch.stack([(other - d[0]).abs().mean(-1) for other in d[1:]], 0).mean(0) / size

    def __call__(self, values, origin=None, vector=None):
        """Per-sample loss [n] of rows `values` (mm, differentiable)."""
        if origin is None:
            origin, vector = self.frame(values)
        points, _centre, size = self.queries(values)
        return self._asymmetry(values, points, origin, vector, size)


class Guide:
    """The sampler hook: a correction of the standardised estimate that lowers the symmetry loss,
    on a schedule (only below START_SIGMA, more iterations as the noise falls). The plane or
    axis is estimated once, at the first guided step, from the estimate of that step."""

    def __init__(self, struct, template, standardiser, seed=0, start_sigma=START_SIGMA,
                 iterations=MAX_ITERATIONS, step=STEP):
        self.loss = SymmetryLoss(struct, seed)
        self.mask = torch.from_numpy(template.mask)
        self.mean = torch.from_numpy(standardiser.mean[template.commands]).float()
        self.std = torch.from_numpy(standardiser.std[template.commands]).float()
        self.start_sigma, self.iterations, self.step = start_sigma, iterations, step
        self.calls = 0  # guided steps taken, for the log
        self.plane = None  # (origin, direction), estimated at the first guided step and kept

    def millimetres(self, standardised):
        return torch.where(self.mask, standardised * self.std + self.mean, torch.zeros_like(standardised))

    def __call__(self, estimate, sigma):
        s = float(sigma.max())
        if s > self.start_sigma:
            return None
        iterations = max(1, round(self.iterations * (1.0 - s / self.start_sigma))) if self.start_sigma > 0 else 1
        delta = torch.zeros_like(estimate, requires_grad=True)
        opt = torch.optim.Adam([delta], lr=self.step)
        base = estimate.detach()
        with torch.enable_grad():
            if self.plane is None:
                self.plane = self.loss.frame(self.millimetres(base))
            origin, vector = self.plane
            for _ in range(iterations):
                opt.zero_grad()
                value = self.loss(self.millimetres(base + delta), origin, vector).sum()
                value.backward()
                delta.grad = torch.where(self.mask, delta.grad, torch.zeros_like(delta.grad))
                opt.step()
        self.calls += 1
        return torch.where(self.mask, delta.detach(), torch.zeros_like(base))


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

