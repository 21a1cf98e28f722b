"""cad.h5 files in the official Img2CAD layout, and `img2cad deepcad import|export`.

What a written cad.h5 holds (official frame and units, see freecad_img2cad.deepcad):
- one float64 dataset of N x 17 rows per part, named by its key: "leg 1", "arm support 2";
- "vec": the rows of every part concatenated, in natural key order (the official files use
  lexicographic order; readers here ignore "vec");
- "<key>_bbox": 12 floats, the part's box in the frame of its first sketch plane: centre (3),
  size (3), x axis (3), y axis (3); the box's z axis is that extrusion's normal;
- "<key>_axis_aligned_bbox": 6 floats, centre (3) and size (3) of the part's axis-aligned box;
- file attributes img2cad_mm_per_unit, img2cad_origin_mm (our point at their origin) and
  img2cad_symmetry_* (the symmetry, official frame), which the official files lack: with them
  an import undoes the export exactly.
Boxes ignore cuts and sample arcs. Import reads only the part datasets and those attributes.
"""

import dataclasses
import math
import os
import sys

import h5py
import numpy as np

from freecad_img2cad import deepcad, files, program
from freecad_img2cad.program import ProgramError, Symmetry

from .clitools import make_output_dir

H5_NAME = "cad.h5"
_DERIVED_SUFFIXES = ("_bbox", "_axis_aligned_bbox")
_MAX_DATASETS = 3 * program.MAX_PARTS + 1


# ----------------------------------------------------------------------------- reading


def read(path, category, size_mm=None):
    """The Program in an official-layout cad.h5 (see deepcad.from_rows for size and frame)."""
    try:
        with h5py.File(path, "r") as f:
            rows = _part_rows(f, path)
            normalisation = _read_normalisation(f.attrs, path)
    except OSError as e:
        raise ProgramError(str(path), "cannot read as HDF5 (%s)" % e) from None
    try:
        return deepcad.from_rows(rows, category, size_mm=size_mm, normalisation=normalisation)
    except ProgramError as e:
        raise ProgramError("%s: %s" % (path, e.path), e.reason) from None


def _part_rows(f, path):
    datasets = []

    def visit(name, obj):
        if isinstance(obj, h5py.Dataset) and name != "vec" and not name.endswith(_DERIVED_SUFFIXES):
            datasets.append((name, obj))
        if len(datasets) > _MAX_DATASETS:
            raise ProgramError(str(path), "more than %d part datasets" % _MAX_DATASETS)

    f.visititems(visit)
    total = 0
    for name, ds in datasets:
        if ds.ndim != 2 or ds.shape[1] != deepcad.N_COLUMNS or not np.issubdtype(ds.dtype, np.number):
            raise ProgramError("%s: dataset %r" % (path, name), "expected numbers of shape N x %d, got %s %s"
                               % (deepcad.N_COLUMNS, ds.dtype, ds.shape))
        total += ds.shape[0]
        if total > deepcad.MAX_ROWS:
            raise ProgramError(str(path), "more than %d rows in all" % deepcad.MAX_ROWS)
    if not datasets:
        raise ProgramError(str(path), "no part datasets (expected datasets such as 'seat 1' of N x 17 rows)")
    return {name: ds[()].astype(np.float64).tolist() for name, ds in datasets}


def _read_normalisation(attrs, path):
    """The Normalisation an export stored, or None for official files."""
    if "img2cad_mm_per_unit" not in attrs:
        return None
    mm_per_unit = _floats(attrs, "img2cad_mm_per_unit", 1, path)[0]
    if mm_per_unit <= 0:
        raise ProgramError(_attribute(path, "img2cad_mm_per_unit"), "must be positive")
    origin = _floats(attrs, "img2cad_origin_mm", 3, path)
    kind = attrs.get("img2cad_symmetry_type", "none")
    kind = kind.decode("utf-8", "replace") if isinstance(kind, bytes) else kind
    if kind not in program.SYMMETRY_TYPES:
        raise ProgramError(_attribute(path, "img2cad_symmetry_type"), "unknown symmetry type %r" % (kind,))
    symmetry = Symmetry()
    if kind != "none":
        order = _floats(attrs, "img2cad_symmetry_order", 1, path)[0]
        if order != int(order):
            raise ProgramError(_attribute(path, "img2cad_symmetry_order"), "must be an integer")
        symmetry = Symmetry(kind, _floats(attrs, "img2cad_symmetry_origin", 3, path),
                            _floats(attrs, "img2cad_symmetry_vector", 3, path), int(order))
    return deepcad.Normalisation(mm_per_unit, origin, symmetry)


def _attribute(path, name):
    return "%s: attribute %s" % (path, name)


def _floats(attrs, name, n, path):
    try:
        values = np.asarray(attrs[name], dtype=np.float64).reshape(-1)
    except (KeyError, TypeError, ValueError):
        raise ProgramError(_attribute(path, name), "missing or not numbers") from None
    if values.shape != (n,) or not np.all(np.isfinite(values)):
        raise ProgramError(_attribute(path, name), "expected %d finite numbers" % n)
    return tuple(float(v) for v in values)


# ----------------------------------------------------------------------------- writing


def datasets(prog):
    """(name -> float64 array, attributes) of the cad.h5 of a program."""
    rows, norm = deepcad.to_rows(prog)
    out = {key: np.asarray(r, dtype=np.float64) for key, r in rows.items()}
    out["vec"] = np.concatenate(list(out.values()), axis=0)
    for part in prog.parts:
        oriented, aligned = deepcad.part_boxes(part, norm)
        out[deepcad.part_key(part) + "_bbox"] = np.asarray(oriented, dtype=np.float64)
        out[deepcad.part_key(part) + "_axis_aligned_bbox"] = np.asarray(aligned, dtype=np.float64)
    attrs = {"img2cad_mm_per_unit": norm.mm_per_unit, "img2cad_origin_mm": list(norm.origin),
             "img2cad_symmetry_type": norm.symmetry.type}
    if norm.symmetry.type != "none":
        attrs.update(img2cad_symmetry_origin=list(norm.symmetry.origin),
                     img2cad_symmetry_vector=list(norm.symmetry.vector), img2cad_symmetry_order=norm.symmetry.order)
    return out, attrs


def write(prog, path):
    """Write the program's cad.h5 atomically: the file is either complete or untouched."""
    _write(datasets(prog), path)


def _write(contents, path):
    data, attrs = contents
    with files.atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            for name, values in data.items():
                f.create_dataset(name, data=values)
            for name, value in attrs.items():
                f.attrs[name] = value


# ----------------------------------------------------------------------------- command line


def main(args):
    """`img2cad deepcad import|export`: one line per failed input on stderr, exit 1 if any failed."""
    if args.direction == "import":
        if args.size is not None and not (math.isfinite(args.size) and args.size > 0):
            print("error: --size must be a positive number of millimetres, got %r" % args.size, file=sys.stderr)
            return 2
        jobs = [(path, os.path.join(args.out, _h5_name(path) + program.SUFFIX)) for path in args.h5]
        convert = _import_one
    else:
        jobs = [(path, os.path.join(args.out, program.stem(path), H5_NAME)) for path in args.programs]
        convert = _export_one
    if not make_output_dir(args.out):
        return 1
    failed, written = 0, {}
    for source, target in jobs:
        try:
            if target in written:
                raise ProgramError(str(source), "its output %s would overwrite that of %s" % (target, written[target]))
            convert(source, target, args)
        except (ProgramError, OSError) as e:
            print("error: %s" % e, file=sys.stderr)
            failed += 1
            continue
        written[target] = source
        print("%s -> %s" % (source, target))
    return 1 if failed else 0


def _h5_name(path):
    """raw_annotated/chair/1234/cad.h5 -> 1234 (the official files are all called cad.h5)."""
    parent = os.path.basename(os.path.dirname(os.path.abspath(path)))
    return parent or program.stem(path)


def _import_one(source, target, args):
    prog = read(source, args.category, size_mm=args.size)
    note = "converted from the official cad.h5 layout (%s)" % _h5_name(source)[:200]
    program.save(dataclasses.replace(prog, metadata={"note": note}), target)


def _export_one(source, target, args):
    contents = datasets(program.load(source))  # fail before creating anything
    directory = os.path.dirname(target)
    created = not os.path.isdir(directory)
    os.makedirs(directory, exist_ok=True)
    try:
        _write(contents, target)
    except BaseException:
        if created and not os.listdir(directory):
            os.rmdir(directory)
        raise
