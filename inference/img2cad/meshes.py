"""Triangle meshes of a built program, every triangle tagged with the part it came from,
and the file writers (STL, OBJ, GLB, STEP).

The fused solid is meshed once, so neighbouring faces share their edge points and
the mesh of a closed solid is watertight; each B-rep face already knows its part
(`kernel.Built.face_parts`), so its triangles inherit that part index. Every writer
writes a temporary file in the target folder and renames it into place.
"""

from dataclasses import dataclass

import cadquery as cq
import numpy as np
import trimesh
from cadquery.occ_impl.exporters.assembly import exportAssembly
from OCP.BRep import BRep_Tool
from OCP.TopAbs import TopAbs_REVERSED
from OCP.TopLoc import TopLoc_Location
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from freecad_img2cad import files
from freecad_img2cad.palette import label_colour

TOLERANCE = 0.2  # mm: largest distance between a triangle and the surface it stands for
ANGULAR_TOLERANCE = 0.1  # rad: largest angle between neighbouring triangles on a curved face
WELD_DISTANCE = 1e-4  # mm: mesh vertices closer than this are one point

STL_DTYPE = np.dtype([("normal", "<f4", (3,)), ("vertices", "<f4", (3, 3)), ("attribute", "<u2")])


@dataclass(frozen=True)
class PartMesh:
    """`mesh.faces[k]` belongs to part `part_ids[k]`, an index into the program's parts."""

    mesh: trimesh.Trimesh
    part_ids: np.ndarray
    part_names: tuple  # "leg_2", by part index
    part_labels: tuple  # "leg", by part index

    def part(self, index):
        """The triangles of one part as their own mesh."""
        return self.mesh.submesh([np.flatnonzero(self.part_ids == index)], append=True)


def tessellate(built, tolerance=TOLERANCE, angular_tolerance=ANGULAR_TOLERANCE):
    """Mesh of the fused solid of a `kernel.Built`, with a part index per triangle."""
    solid = built.solid
    solid.mesh(tolerance, angular_tolerance)
    vertices, triangles, part_ids, offset = [], [], [], 0
    for face, part in zip(solid.Faces(), built.face_parts):
        location = TopLoc_Location()
        tri = BRep_Tool.Triangulation_s(face.wrapped, location)
        if tri is None:
            raise ValueError("OCCT could not mesh a face of part %s" % built.parts[part].name)
        trsf = location.Transformation()
        nodes = [tri.Node(i).Transformed(trsf) for i in range(1, tri.NbNodes() + 1)]
        vertices.extend((p.X(), p.Y(), p.Z()) for p in nodes)
        order = (0, 2, 1) if face.wrapped.Orientation() == TopAbs_REVERSED else (0, 1, 2)
        for t in tri.Triangles():
            corners = (t.Value(1), t.Value(2), t.Value(3))
            triangles.append(tuple(corners[k] + offset - 1 for k in order))
            part_ids.append(part)
        offset += len(nodes)
    vertices, triangles, part_ids = weld(np.asarray(vertices, dtype=float), np.asarray(triangles, dtype=np.int64),
                                         np.asarray(part_ids, dtype=np.int64))
    prog = built.program
    return PartMesh(trimesh.Trimesh(vertices, triangles, process=False), part_ids,
                    tuple(p.name for p in prog.parts), tuple(p.label for p in prog.parts))


def weld(vertices, triangles, part_ids, distance=WELD_DISTANCE):
    """Merge vertices closer than `distance` and drop the triangles that collapse.

    Faces are meshed separately, so a shared edge appears once per face; booleans
    also leave micrometre edges whose two ends the mesher keeps apart.
    """
    pairs = cKDTree(vertices).query_pairs(distance, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(vertices),) * 2)
    _, group = connected_components(graph, directed=False)
    _, first = np.unique(group, return_index=True)
    faces = group[triangles]
    keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 2] != faces[:, 0])
    return vertices[first], faces[keep], part_ids[keep]


def write_stl(part_mesh, path):
    """Binary STL. Each facet's 2-byte attribute field holds its part index (program.parts order)."""
    mesh = part_mesh.mesh
    records = np.zeros(len(mesh.faces), dtype=STL_DTYPE)
    records["normal"] = mesh.face_normals
    records["vertices"] = mesh.vertices[mesh.faces]
    records["attribute"] = part_mesh.part_ids
    header = np.zeros(80, dtype=np.uint8)
    text = b"img2cad: facet attribute = part index"
    header[:len(text)] = np.frombuffer(text, dtype=np.uint8)

    def write(tmp):
        with open(tmp, "wb") as f:
            f.write(header.tobytes())
            f.write(np.uint32(len(records)).tobytes())
            f.write(records.tobytes())

    atomic_write(path, write)


def write_obj(part_mesh, path):
    """Wavefront OBJ: shared vertices, then one `g <part name>` group of faces per part."""
    mesh = part_mesh.mesh
    lines = ["# img2cad: one group per part"]
    lines.extend("v %.6f %.6f %.6f" % tuple(v) for v in mesh.vertices)
    for index, name in enumerate(part_mesh.part_names):
        faces = mesh.faces[part_mesh.part_ids == index] + 1
        if len(faces):
            lines.append("g %s" % name)
            lines.extend("f %d %d %d" % tuple(f) for f in faces)

    def write(tmp):
        with open(tmp, "w", encoding="ascii") as f:
            f.write("\n".join(lines) + "\n")

    atomic_write(path, write)


def write_glb(part_mesh, path):
    """Binary glTF with one mesh per part, named after the part and coloured by its label."""
    scene = trimesh.Scene()
    for index, (name, label) in enumerate(zip(part_mesh.part_names, part_mesh.part_labels)):
        piece = part_mesh.part(index)
        if len(piece.faces):
            rgba = [int(round(255 * c)) for c in label_colour(label)] + [255]
            piece.visual = trimesh.visual.ColorVisuals(piece, face_colors=rgba)
            scene.add_geometry(piece, geom_name=name, node_name=name)
    data = scene.export(file_type="glb")

    def write(tmp):
        with open(tmp, "wb") as f:
            f.write(data)

    atomic_write(path, write)


def write_step(built, path, name):
    """AP214 STEP of the fused solid named `name`; each face is named and coloured after its part."""
    assembly = cq.Assembly(built.solid, name=name)
    for face, part in zip(built.solid.Faces(), built.face_parts):
        assembly.addSubshape(face, name=built.parts[part].name,
                             color=cq.Color(*label_colour(built.program.parts[part].label)))

    def write(tmp):
        if not exportAssembly(assembly, tmp):
            raise OSError("OCCT could not write the STEP file")

    atomic_write(path, write)


def atomic_write(path, write):
    """Call write(tmp) on a temporary file next to `path`, then rename it to `path`."""
    with files.atomic_path(path) as tmp:
        write(tmp)
