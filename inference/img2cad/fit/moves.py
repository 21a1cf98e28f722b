"""The free attributes the fit may change, as one vector, and what they do to a program.

The fit does not move every number of a program: it moves the object and its parts the way
an engineer would edit the FreeCAD spreadsheet. The vector holds, in a normalised space
(zero = the candidate as it is):
- the object's size along x, y and z (log scale about the footprint centre, so the floor stays
  at z = 0);
- for each group of linked parts (same label and structure, as `parameters.py` links them in
  the spreadsheet: `leg_0`…`leg_3`), the first instance's size along its own sketch axes (log
  scale about its centre) and its position (in units of the object's largest side).

Copies follow their first instance as their spreadsheet formulas would: the same scale in
their own frame; on each axis the same move where their positions are equal (an equal
cell), the mirrored move where they mirror about the object's middle (a negated cell), none
where they differ (an unlinked cell: slats at other heights stay); or the move turned with
them about the rotational axis (spokes).

`affines(x)` gives each part's 3 x 4 world transform (for the rasterizer, no rebuild), and
`program(x)` applies the same transforms to the program's numbers: exact for sketch planes
aligned with the transform's axes (the generator's furniture), and otherwise the plane keeps
its orientation and its sketch is scaled along its own axes (arcs keep their sweep, circles
take the mean scale).
"""

import math
from dataclasses import dataclass

import numpy as np

from freecad_img2cad import parameters, program

SIGMA_OBJECT = 0.25  # prior std of the object's log scale per axis
SIGMA_PART = 0.25  # prior std of a group's log scale per axis
SIGMA_MOVE = 0.06  # prior std of a group's move, in object sizes
MIRROR_TOL = 0.02  # of the object's largest side: centres this close count as mirrored
MAX_LOG_SCALE = 1.0
IDENTITY = np.eye(3, 4)  # |log scale| is clipped here: the fit never shrinks or grows a part more than e-fold


@dataclass(frozen=True)
class Group:
    master: int  # part index of the first instance
    members: tuple  # part indices, master first
    follow: tuple  # per member: 3 x 3 map of the master's move onto the member's move


def _frame(part):
    return np.array(part.extrusions[0].plane.matrix, float)


def _centre(part):
    pts = np.array([c for e in part.extrusions if e.operation != "cut" for c in program.extrusion_corners(e)], float)
    return (pts.min(axis=0) + pts.max(axis=0)) / 2.0


def _follow_map(prog, master_centre, copy_centre, middle, size):
    """3 x 3 map of the master's move onto a copy's (see the module docstring)."""
    s = prog.symmetry
    if s.type == "rotational" and abs(abs(s.vector[2]) - 1.0) < 1e-6:
        a = master_centre[:2] - np.asarray(s.origin[:2], float)
        b = copy_centre[:2] - np.asarray(s.origin[:2], float)
        if abs(np.linalg.norm(a) - np.linalg.norm(b)) < MIRROR_TOL * size and np.linalg.norm(a) > MIRROR_TOL * size:
            angle = math.atan2(a[0] * b[1] - a[1] * b[0], a @ b)
            c, n = math.cos(angle), math.sin(angle)
            return np.array(((c, -n, 0.0), (n, c, 0.0), (0.0, 0.0, 1.0)))
    signs = np.zeros(3)
    for axis in range(3):
        m, c = master_centre[axis] - middle[axis], copy_centre[axis] - middle[axis]
        if abs(m - c) < MIRROR_TOL * size:
            signs[axis] = 1.0  # an equal cell
        elif axis < 2 and abs(m + c) < MIRROR_TOL * size:
            signs[axis] = -1.0  # a negated cell (furniture never mirrors top to bottom)
    return np.diag(signs)


class Moves:
    """The fit's free attributes of one program (see the module docstring)."""

    def __init__(self, prog):
        self.prog = prog
        lo, hi = (np.array(v, float) for v in program.bounding_box(prog))
        self.size = float(max(hi - lo))
        self.floor_centre = np.array(((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 0.0))
        middle = (lo + hi) / 2.0
        self.frames = [_frame(p) for p in prog.parts]
        self.centres = [_centre(p) for p in prog.parts]
        masters = parameters._masters(prog)
        members = {}
        for i in range(len(prog.parts)):
            members.setdefault(masters.get(i, i), []).append(i)
        self.groups = tuple(Group(m, tuple(idx), tuple(
            np.eye(3) if i == m else _follow_map(prog, self.centres[m], self.centres[i], middle, self.size)
            for i in idx)) for m, idx in sorted(members.items()))
        self.dims = 3 + 6 * len(self.groups)

    def sigmas(self):
        """Prior std of every entry of the vector: the prior is sum((x / sigma)^2)."""
        return np.concatenate([np.full(3, SIGMA_OBJECT)] + [np.r_[np.full(3, SIGMA_PART), np.full(3, SIGMA_MOVE)]
                                                            for _ in self.groups])

    def zero(self):
        return np.zeros(self.dims)

    def affines(self, x):
        """(parts, 3, 4) world transform of every part under the vector `x`."""
        x = np.asarray(x, float)
        obj = np.diag(np.exp(np.clip(x[:3], -MAX_LOG_SCALE, MAX_LOG_SCALE)))
        out = np.zeros((len(self.prog.parts), 3, 4))
        for g, group in enumerate(self.groups):
            k = 3 + 6 * g
            scale = np.exp(np.clip(x[k:k + 3], -MAX_LOG_SCALE, MAX_LOG_SCALE))
            move = x[k + 3:k + 6] * self.size
            for i, follow in zip(group.members, group.follow):
                r, c = self.frames[i], self.centres[i]
                part = r @ np.diag(scale) @ r.T  # the part's own sketch axes
                linear = obj @ part
                # v -> obj (c + part (v - c) + move - floor) + floor
                shift = obj @ (c - part @ c + follow @ move - self.floor_centre) + self.floor_centre
                out[i, :, :3], out[i, :, 3] = linear, shift
        return out

    def program(self, x):
        """The program with the transforms of `affines(x)` applied to its numbers (validated)."""
        transforms = self.affines(x)
        parts = tuple(p if np.allclose(transforms[i], IDENTITY, rtol=0.0, atol=1e-12) else
                      program.Part(p.label, p.instance, tuple(_moved_extrusion(e, transforms[i]) for e in p.extrusions))
                      for i, p in enumerate(self.prog.parts))
        scale = np.exp(np.clip(np.asarray(x[:3], float), -MAX_LOG_SCALE, MAX_LOG_SCALE))
        symmetry = self.prog.symmetry if np.all(scale == 1.0) else _moved_symmetry(self.prog.symmetry, scale,
                                                                                   self.floor_centre)
        out = program.Program(self.prog.category, parts, symmetry,
                              dict(self.prog.metadata))
        program.validate(out)
        return out


def _moved_extrusion(ext, affine):
    linear, shift = affine[:, :3], affine[:, 3]
    r = np.array(ext.plane.matrix, float)
    su, sv, sn = (float(np.linalg.norm(linear @ r[:, i])) for i in range(3))
    origin = tuple(float(v) for v in linear @ np.asarray(ext.plane.origin, float) + shift)

    def point(p):
        return (p[0] * su, p[1] * sv)

    def loop(lp):
        return lp.mapped(point, lambda radius: radius * math.sqrt(su * sv))

    profile = program.Profile(loop(ext.profile.outer), tuple(loop(h) for h in ext.profile.holes))
    extent = program.Extent(ext.extent.type, ext.extent.distance * sn, ext.extent.distance2 * sn)
    return program.Extrusion(program.Plane(origin, ext.plane.rotation), profile, extent, ext.operation)


def _moved_symmetry(symmetry, scale, floor_centre):
    """The mirror plane or axis moves with the object's scale about its footprint centre."""
    if symmetry.type == "none":
        return symmetry
    origin = floor_centre + scale * (np.asarray(symmetry.origin, float) - floor_centre)
    return program.Symmetry(symmetry.type, tuple(float(v) for v in origin), symmetry.vector, symmetry.order)
