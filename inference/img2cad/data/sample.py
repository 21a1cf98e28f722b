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
import tempfile
from dataclasses import dataclass

import cv2
import numpy as np

from freecad_img2cad import program, structure

from .. import kernel, meshes
from . import chairs, dataset, renders, storage, tables
from .assembly import Dice

MODULES = {"chair": chairs, "table": tables, "storagefurniture": storage}  # each: STYLES, MIXES, generate
GENERATORS = {category: module.generate for category, module in MODULES.items()}
MIXES = ("default", "home")  # style weights: the MIXES tables beside each category's STYLES
STYLE_SETS = ("all", "training")  # training: never a held-out style (dataset.HELDOUT_STYLES)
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


def style_weights(category, mix="default", styles="all"):
    """{style: weight} the generator of `category` draws its style from: the `mix` table (see
    MIXES), without the held-out styles when `styles` is "training"."""
    _check_category(category)
    tables = MODULES[category].MIXES
    if mix not in tables:
        raise ValueError("unknown style mix %r (expected one of: %s)" % (mix, ", ".join(tables)))
    if styles not in STYLE_SETS:
        raise ValueError("unknown style set %r (expected one of: %s)" % (styles, ", ".join(STYLE_SETS)))
    held_out = dataset.HELDOUT_STYLES.get(category, ()) if styles == "training" else ()
    return {style: w for style, w in tables[mix].items() if style not in held_out and w > 0}


def draw_program(category, seed, mix="default", styles="all"):
    """(style, program) straight from the generator: valid as a program, not yet built."""
    style, prog = _drawn(category, seed, style_weights(category, mix, styles))
    program.validate(prog)
    return style, prog


def _drawn(category, seed, weights):
    return GENERATORS[category](Dice(seed), weights)  # kernel.build validates it


def valid_object(category, seed, mix="default", styles="all"):
    """(attempt, style, program, part mesh, rejection reasons) of the first draw that builds."""
    weights = style_weights(category, mix, styles)
    rejected = []
    for attempt in range(MAX_ATTEMPTS):
        style = "not drawn"
        try:
            style, prog = _drawn(category, seed if attempt == 0 else derived_seed(seed, attempt), weights)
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


def generate(category, seed, views=2, size=512, points=POINTS, sample_id=None, mix="default", styles="all",
             cluttered=0):
    """The whole ground truth of one object; a plain function of its arguments. `mix` and `styles`
    choose the style weights (style_weights); the last `cluttered` views get a photo-like busy
    background (room or clutter), the others any background."""
    if not 0 <= cluttered <= views:
        raise ValueError("cluttered views must be from 0 to the %d views, got %d" % (views, cluttered))
    attempt, style, prog, part_mesh, rejected = valid_object(category, seed, mix, styles)
    pts, normals, parts = point_cloud(part_mesh, points, derived_seed(seed, "points"))
    rng = np.random.default_rng(derived_seed(seed, "render"))
    rendered = tuple(_renderer(size).render(part_mesh, rng, views, cluttered)) if views else ()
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
    def fill(tmp):
        _write_files(sample, tmp)
        record = summary(sample)
        with open(os.path.join(tmp, SAMPLE_FILE), "w", encoding="utf-8") as f:
            json.dump(record, f, indent=1)
        return record

    return _atomic_folder(directory, sample.id, fill)


def files_of(sample):
    """{file name: bytes} of the folder `write` makes, made in a local temp folder: what a remote
    worker (`img2cad data generate --ray`) sends back to be stored by `write_files`."""
    with tempfile.TemporaryDirectory(prefix=TEMP_PREFIX) as tmp:
        folder = os.path.join(tmp, sample.id)
        write(sample, folder)
        out = {}
        for name in sorted(os.listdir(folder)):
            with open(os.path.join(folder, name), "rb") as f:
                out[name] = f.read()
        return out


def write_files(files, directory):
    """Store `files_of`'s files into `directory` as atomically as `write`; returns the summary."""
    def fill(tmp):
        for name, data in files.items():
            if os.path.basename(name) != name or name.startswith("."):
                raise OSError("refusing the file name %r" % name)
            with open(os.path.join(tmp, name), "wb") as f:
                f.write(data)
        return json.loads(files[SAMPLE_FILE].decode("utf-8"))

    return _atomic_folder(directory, os.path.basename(directory), fill)


def _atomic_folder(directory, identifier, fill):
    """fill(temp folder) beside `directory`, then one rename: the folder is complete or absent."""
    parent = os.path.dirname(os.path.abspath(directory))
    tmp = os.path.join(parent, "%s%s-%d-%s" % (TEMP_PREFIX, identifier, os.getpid(), os.urandom(4).hex()))
    os.mkdir(tmp)  # unlike mkdtemp, an ordinary folder's mode
    try:
        record = fill(tmp)
        os.rename(tmp, directory)
        return record
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def temp_owner(name):
    """The sample id a temp folder of `write` was made for (None: not one of its names)."""
    if not name.startswith(TEMP_PREFIX):
        return None
    parts = name[len(TEMP_PREFIX):].rsplit("-", 2)
    if len(parts) != 3 or not parts[1].isdigit():
        return None
    return parts[0]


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

