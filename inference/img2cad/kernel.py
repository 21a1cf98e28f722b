"""CadQuery (OCCT) kernel: a program becomes one B-rep solid per part and their union.

OCCT fails quietly on bad geometry (zero volume, invalid solids, cuts that leave
nothing), so every step is checked and a failure becomes a `KernelError` naming
the part and extrusion. OCCT can also hang or crash: build untrusted programs
through `img2cad.sandbox`.

Semantics: a part's extrusions apply in order (join fuses, cut subtracts from
that part only); the object is the union of the parts. The union is made by one
general fuse whose history traces every face of the object back to its part.
"""

from dataclasses import dataclass
from typing import NamedTuple

import cadquery as cq
from OCP.BRepAlgoAPI import BRepAlgoAPI_Fuse
from OCP.TopTools import TopTools_ListOfShape

from freecad_img2cad import planar, program

MIN_VOLUME = 1e-6  # mm^3: anything smaller is a degenerate solid
VOLUME_RTOL = 1e-6  # a join may not lose, and a cut may not add, more than this fraction
FUSE_RTOL = 1e-3  # the fused object against its parts: OCCT's volumes of curved unions drift by ~0.05 %


class KernelError(program.ProgramError):
    """The program is well-formed but its geometry cannot be built."""


class BuiltPart(NamedTuple):
    index: int  # into program.parts
    name: str  # e.g. "leg_2"
    shape: cq.Shape


@dataclass(frozen=True)
class Built:
    """A built program. `face_parts[k]` is the part index of `solid.Faces()[k]`."""

    program: program.Program
    parts: tuple  # BuiltPart, one per program part
    solid: cq.Shape  # union of the parts
    face_parts: tuple
    volume: float
    n_solids: int
    warnings: tuple  # legal but suspicious results: disjoint parts or object, cuts that miss


def build(prog):
    """Program -> Built. Raises ProgramError for a malformed program, KernelError for bad geometry."""
    program.validate(prog)  # checks every number first: OCCT hangs on inf
    warnings = []
    parts = tuple(BuiltPart(i, p.name, _build_part(i, p, warnings)) for i, p in enumerate(prog.parts))
    solid, face_parts = _fuse(parts)
    volume = _checked_volume(solid, "object")
    part_volumes = [p.shape.Volume() for p in parts]
    if volume < max(part_volumes) * (1 - FUSE_RTOL) or volume > sum(part_volumes) * (1 + FUSE_RTOL):
        raise KernelError("object", "fusing the parts gave volume %.6g mm^3, outside [largest part %.6g, sum %.6g]"
                          % (volume, max(part_volumes), sum(part_volumes)))
    solids = solid.Solids()
    if len(solids) > 1:
        warnings.append("object: %d disjoint solids: %s" % (len(solids), _solid_groups(solid, face_parts, parts)))
    return Built(prog, parts, solid, tuple(face_parts), volume, len(solids), tuple(warnings))


def extrusion_solid(ext, path="extrusion"):
    """The prism of one extrusion, checked."""
    low, high = ext.extent.span()
    n = ext.plane.normal
    try:
        face = _face(ext.plane, ext.profile, low)
        if not face.isValid():
            raise KernelError(path + ".profile", "OCCT made an invalid face from the profile")
        solid = cq.Solid.extrudeLinear(face, cq.Vector(*(c * (high - low) for c in n)))
    except KernelError:
        raise
    except Exception as e:  # OCP exception classes share no useful base
        raise KernelError(path, "OCCT could not build the extrusion (%s)" % _describe(e)) from None
    _checked_volume(solid, path)
    return solid


def _build_part(index, part, warnings):
    where = "parts[%d] (%s)" % (index, part.name)
    shape = None
    for j, ext in enumerate(part.extrusions):
        path = "%s.extrusions[%d]" % (where, j)
        tool = extrusion_solid(ext, path)
        if shape is None:
            shape = tool
            continue
        before, tool_volume = shape.Volume(), tool.Volume()
        try:
            shape = (shape.fuse(tool) if ext.operation == "join" else shape.cut(tool)).clean()
        except Exception as e:
            raise KernelError(path, "OCCT %s failed (%s)" % (ext.operation, _describe(e))) from None
        if ext.operation == "cut" and _total_volume(shape) <= MIN_VOLUME:
            raise KernelError(path, "the cut removes the whole part")
        after = _checked_volume(shape, path)
        if ext.operation == "join" and after < max(before, tool_volume) * (1 - VOLUME_RTOL):
            raise KernelError(path, "join lost volume (%.6g -> %.6g mm^3)" % (before, after))
        if ext.operation == "cut":
            if after > before * (1 + VOLUME_RTOL):
                raise KernelError(path, "cut added volume (%.6g -> %.6g mm^3)" % (before, after))
            if after >= before * (1 - VOLUME_RTOL):
                warnings.append("%s: the cut misses the part and removes nothing" % path)
    n = len(shape.Solids())
    if n > 1:
        warnings.append("%s: made of %d disjoint solids" % (where, n))
    return shape


def _face(plane, profile, offset):
    """The profile as a planar face in world space, `offset` along the plane normal."""
    n = plane.normal

    def at(uv):
        p = plane.to_world(uv)
        return cq.Vector(*(p[i] + n[i] * offset for i in range(3)))

    wires = [_wire(loop, at, cq.Vector(*n)) for loop in profile.loops]
    return cq.Face.makeFromWires(wires[0], wires[1:])


def _wire(loop, at, normal):
    if loop.is_circle:
        c = loop.curves[0]
        return cq.Wire.assembleEdges([cq.Edge.makeCircle(c.radius, at(c.center), normal)])
    # The last curve ends exactly at the start, so the wire closes without a gap.
    ends = [c.end for c in loop.curves[:-1]] + [loop.start]
    edges, start = [], loop.start
    for curve, end in zip(loop.curves, ends):
        if isinstance(curve, program.Arc):
            mid = planar.arc_mid(start, end, curve.sweep)
            edges.append(cq.Edge.makeThreePointArc(at(start), at(mid), at(end)))
        else:
            edges.append(cq.Edge.makeLine(at(start), at(end)))
        start = end
    return cq.Wire.assembleEdges(edges)


def _fuse(parts):
    """Union of the part shapes, and the part index of every face of the union."""
    if len(parts) == 1:
        shape = parts[0].shape
        return shape, [0] * len(shape.Faces())
    op = BRepAlgoAPI_Fuse()
    op.SetArguments(_shape_list([parts[0].shape]))
    op.SetTools(_shape_list([p.shape for p in parts[1:]]))
    op.SetRunParallel(False)
    op.SetUseOBB(True)  # oriented boxes prune part pairs that cannot touch
    try:
        op.Build()
        if not op.IsDone():
            raise KernelError("object", "OCCT could not fuse the parts")
        result = cq.Shape.cast(op.Shape())
    except KernelError:
        raise
    except Exception as e:
        raise KernelError("object", "OCCT could not fuse the parts (%s)" % _describe(e)) from None
    owner = {}
    for part in parts:
        for face in part.shape.Faces():
            images = list(op.Modified(face.wrapped))
            if not images and not op.IsDeleted(face.wrapped):
                images = [face.wrapped]
            for image in images:
                owner.setdefault(cq.Face(image), part.index)
    faces = result.Faces()
    untraced = sum(1 for f in faces if f not in owner)
    if untraced:
        raise KernelError("object", "could not trace %d of %d faces of the union back to a part" % (untraced, len(faces)))
    return result, [owner[f] for f in faces]


def _shape_list(shapes):
    out = TopTools_ListOfShape()
    for s in shapes:
        out.Append(s.wrapped)
    return out


def _solid_groups(solid, face_parts, parts):
    """'{seat_0, leg_0} | {leg_3}': which parts make up each disjoint solid."""
    part_of = {f: i for f, i in zip(solid.Faces(), face_parts)}
    groups = []
    for s in solid.Solids():
        indices = sorted({part_of[f] for f in s.Faces()})
        groups.append("{%s}" % ", ".join(parts[i].name for i in indices))
    return " | ".join(groups)


def _total_volume(shape):
    return sum(s.Volume() for s in shape.Solids())


def _checked_volume(shape, path):
    """Volume of a shape that must be a valid, non-empty solid."""
    try:
        valid = shape.isValid()
        volume = _total_volume(shape)
    except Exception as e:
        raise KernelError(path, "OCCT could not check the result (%s)" % _describe(e)) from None
    if not valid:
        raise KernelError(path, "OCCT made an invalid solid")
    if not shape.Solids():
        raise KernelError(path, "the result has no solid")
    if volume <= MIN_VOLUME:
        raise KernelError(path, "the result has zero volume (%.3g mm^3)" % volume)
    return volume


def _describe(exc):
    text = str(exc).strip()
    return "%s: %s" % (type(exc).__name__, text) if text else type(exc).__name__
