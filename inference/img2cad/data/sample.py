"""One sample as a plain function of (category, seed): a program the kernel builds into one
valid, connected, watertight solid, and all of its ground truth.

`generate` draws a program; when the kernel rejects it (or it falls apart into several
solids, a cut misses, the mesh leaks) it draws again from a seed derived from the first,
so no failure is ever kept and the outcome is still fixed by (category, seed). `write`
stores a sample in a fresh folder atomically (temp folder, then one rename).
"""

import hashlib
import json
import os
import shutil
from dataclasses import dataclass

import cv2
import numpy as np

from freecad_img2cad import program, structure

from .. import kernel, meshes
from . import chairs, renders, storage, tables
from .assembly import Dice

GENERATORS = {"chair": chairs.generate, "table": tables.generate, "storagefurniture": storage.generate}
GENERATOR_VERSION = 1  # bump whenever a change alters what a (category, seed) generates
MAX_ATTEMPTS = 25
POINTS = 10000
JPEG_QUALITY = 95
SAMPLE_FILE = "sample.json"
TEMP_PREFIX = ".tmp-sample-"


class GenerationError(RuntimeError):
    """No valid object came out of MAX_ATTEMPTS draws (a generator bug, never expected)."""


@dataclass(frozen=True)
class Sample:
    id: str
    category: str
    seed: int  # the object seed; attempt k > 0 drew from derived_seed(seed, k)
    attempt: int
    style: str
    program: program.Program
    structure: str  # the stage-1 target text
    part_mesh: meshes.PartMesh  # fused mesh, a part index per triangle
    points: np.ndarray  # (N, 3) float32 surface points
    normals: np.ndarray  # (N, 3) float32
    point_parts: np.ndarray  # (N,) part index of each point
    views: tuple  # renders.View, the frontal one first
    rejected: tuple  # why earlier attempts were rejected


def derived_seed(*parts):
    """A 63-bit seed from any printable parts, the same in every process and Python version."""
    digest = hashlib.sha256(":".join(str(p) for p in parts).encode("utf-8")).digest()
    return int.from_bytes(digest[:8], "big") >> 1


def object_seed(category, seed, index):
    return derived_seed("object", category, seed, index)


def _check_category(category):
    if category not in GENERATORS:
        raise ValueError("unknown category %r (expected one of: %s)" % (category, ", ".join(GENERATORS)))


def draw_program(category, seed):
    """(style, program) straight from the generator: valid as a program, not yet built."""
    _check_category(category)
    style, prog = GENERATORS[category](Dice(seed))
    program.validate(prog)
    return style, prog


def _drawn(category, seed):
    return GENERATORS[category](Dice(seed))  # kernel.build validates it


def valid_object(category, seed):
    """(attempt, style, program, part mesh, rejection reasons) of the first draw that builds."""
    _check_category(category)
    rejected = []
    for attempt in range(MAX_ATTEMPTS):
        style = "not drawn"
        try:
            style, prog = _drawn(category, seed if attempt == 0 else derived_seed(seed, attempt))
            built = kernel.build(prog)
            problem = "; ".join(built.warnings) if built.warnings else None
            part_mesh = None if problem else meshes.tessellate(built)
            if part_mesh is not None and not part_mesh.mesh.is_watertight:
                problem = "the mesh is not watertight"
        except (program.ProgramError, ValueError) as e:  # KernelError is a ProgramError
            problem = str(e)
        if problem is None:
            return attempt, style, prog, part_mesh, tuple(rejected)
        rejected.append("attempt %d (%s): %s" % (attempt, style, problem))
    raise GenerationError("%s seed %d: no valid object in %d attempts; last: %s" % (category, seed, MAX_ATTEMPTS, rejected[-1]))


def point_cloud(part_mesh, count, seed):
    """`count` points spread over the surface by area, with normals and part indices."""
    mesh = part_mesh.mesh
    points, faces = mesh.sample(count, return_index=True, seed=seed)
    return (points.astype(np.float32), mesh.face_normals[faces].astype(np.float32),
            part_mesh.part_ids[faces].astype(np.int16))


_RENDERERS = {}


def _renderer(size):
    """The process's renderer for this size (windows are expensive; one is reused)."""
    if size not in _RENDERERS:
        _RENDERERS[size] = renders.Renderer(size)
    return _RENDERERS[size]


def generate(category, seed, views=2, size=512, points=POINTS, sample_id=None):
    """The whole ground truth of one object; a plain function of its arguments."""
    attempt, style, prog, part_mesh, rejected = valid_object(category, seed)
    pts, normals, parts = point_cloud(part_mesh, points, derived_seed(seed, "points"))
    rng = np.random.default_rng(derived_seed(seed, "render"))
    rendered = tuple(_renderer(size).render(part_mesh, rng, views)) if views else ()
    text = structure.to_text(structure.structure_of(prog))
    return Sample(sample_id or "%s-%d" % (category, seed), category, seed, attempt, style, prog, text, part_mesh,
                  pts, normals, parts, rendered, rejected)


def summary(sample):
    """The JSON record of a sample: what the manifest and the statistics are made of."""
    prog = sample.program
    labels = {}
    for p in prog.parts:
        labels[p.label] = labels.get(p.label, 0) + 1
    lo, hi = program.bounding_box(prog)
    return {
        "id": sample.id, "category": sample.category, "seed": sample.seed, "attempt": sample.attempt,
        "style": sample.style,
        "symmetry": {"type": prog.symmetry.type, "order": prog.symmetry.order},
        "parts": len(prog.parts), "labels": labels,
        "extrusions": sum(len(p.extrusions) for p in prog.parts),
        "cuts": sum(e.operation == "cut" for p in prog.parts for e in p.extrusions),
        "structure_sha1": hashlib.sha1(sample.structure.encode("utf-8")).hexdigest(),
        "triangles": int(len(sample.part_mesh.mesh.faces)),
        "size_mm": [round(hi[i] - lo[i], 3) for i in range(3)],
        "views": [{"image": "view_%02d.jpg" % k, "mask": "view_%02d_mask.png" % k, "camera": "view_%02d.json" % k,
                   "kind": v.camera["view"]} for k, v in enumerate(sample.views)],
        "rejected": list(sample.rejected),
    }


def write(sample, directory):
    """Write the sample into `directory` (which must not exist yet) atomically; returns its summary.

    Files: program.img2cad.json, structure.txt, mesh.npz (vertices, faces, face_parts,
    part_names, part_labels), points.npz (points, normals, part_ids, label_ids, vocabulary),
    view_KK.jpg / view_KK_mask.png / view_KK.json (camera and randomisation), sample.json."""
    parent = os.path.dirname(os.path.abspath(directory))
    tmp = os.path.join(parent, "%s%s-%d-%s" % (TEMP_PREFIX, sample.id, os.getpid(), os.urandom(4).hex()))
    os.mkdir(tmp)  # unlike mkdtemp, an ordinary folder's mode
    try:
        _write_files(sample, tmp)
        record = summary(sample)
        with open(os.path.join(tmp, SAMPLE_FILE), "w", encoding="utf-8") as f:
            json.dump(record, f, indent=1)
        os.rename(tmp, directory)
        return record
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _write_files(sample, folder):
    program.save(sample.program, os.path.join(folder, "program" + program.SUFFIX))
    with open(os.path.join(folder, "structure.txt"), "w", encoding="utf-8") as f:
        f.write(sample.structure)
    pm = sample.part_mesh
    np.savez_compressed(os.path.join(folder, "mesh.npz"), vertices=pm.mesh.vertices.astype(np.float32),
                        faces=pm.mesh.faces.astype(np.int32), face_parts=pm.part_ids.astype(np.int16),
                        part_names=np.array(pm.part_names), part_labels=np.array(pm.part_labels))
    vocabulary = program.VOCABULARY[sample.category]
    label_of_part = np.array([vocabulary.index(label) for label in pm.part_labels], dtype=np.int16)
    np.savez_compressed(os.path.join(folder, "points.npz"), points=sample.points, normals=sample.normals,
                        part_ids=sample.point_parts, label_ids=label_of_part[sample.point_parts],
                        vocabulary=np.array(vocabulary), part_names=np.array(pm.part_names))
    for k, view in enumerate(sample.views):
        stem = os.path.join(folder, "view_%02d" % k)
        if not cv2.imwrite(stem + ".jpg", view.image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]):
            raise OSError("could not write %s.jpg" % stem)
        if not cv2.imwrite(stem + "_mask.png", view.mask.astype(np.uint8) * 255):
            raise OSError("could not write %s_mask.png" % stem)
        with open(stem + ".json", "w", encoding="utf-8") as f:
            json.dump({"camera": view.camera, "look": view.look}, f, indent=1)

