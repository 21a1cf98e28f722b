"""The official Img2CAD dataset layout, read into the same `dataset.Record` interface as ours:

    ROOT/raw_annotated/<cat>/<id>/cad.h5     the CAD program (see img2cad.deepcad_h5)
    ROOT/raw_annotated/<cat>/<id>/raw.obj    the original mesh (the Chamfer reference)
    ROOT/blender_renderings/<id>.png         one render per object
    ROOT/sym_labels/<id>.txt                 1 rotational, 2 reflection, 3 none
    ROOT/splits/<cat>_train_ids.txt, <cat>_test_ids.txt

The official release has no validation split and no labelled point clouds; <cat> may be
spelt like ours (chair, table, storagefurniture) or cabinet / StorageFurniture.
"""

import os

from .dataset import DatasetError, Record

SYMMETRY_CODES = {"1": "rotational", "2": "reflection", "3": "none"}
SPLITS = ("train", "test")
ALIASES = {"chair": ("chair",), "table": ("table",), "storagefurniture": ("storagefurniture", "cabinet", "storage")}


def records(root, category, split=None):
    """Records of one category, in split-file order; `split` is train, test or None (both)."""
    if category not in ALIASES:
        raise DatasetError(root, "unknown category %r (expected one of: %s)" % (category, ", ".join(ALIASES)))
    if split is not None and split not in SPLITS:
        raise DatasetError(root, "the official layout has only the splits %s, not %r" % (" and ".join(SPLITS), split))
    name = _category_name(os.path.join(root, "raw_annotated"), category)
    out = []
    for which in (SPLITS if split is None else (split,)):
        for identifier in _split_ids(root, name, which):
            out.append(_record(root, category, name, identifier, which))
    return out


def _category_name(folder, category):
    """How this copy of the dataset spells the category (its folder under raw_annotated)."""
    try:
        entries = os.listdir(folder)
    except OSError as e:
        raise DatasetError(folder, "cannot list (%s)" % (e.strerror or e)) from None
    for entry in sorted(entries):
        if entry.lower() in ALIASES[category] and os.path.isdir(os.path.join(folder, entry)):
            return entry
    raise DatasetError(folder, "no folder for category %s (looked for %s)" % (category, ", ".join(ALIASES[category])))


def _split_ids(root, name, which):
    folder = os.path.join(root, "splits")
    wanted = "%s_%s_ids.txt" % (name.lower(), which)
    matches = [f for f in (os.listdir(folder) if os.path.isdir(folder) else ()) if f.lower() == wanted]
    if not matches:
        raise DatasetError(os.path.join(folder, wanted), "missing split file")
    path = os.path.join(folder, matches[0])
    with open(path, encoding="utf-8") as f:
        ids = [line.strip() for line in f if line.strip() and not line.startswith("#")]
    for k, identifier in enumerate(ids):
        if os.sep in identifier or identifier in (".", ".."):
            raise DatasetError("%s:%d" % (path, k + 1), "not an object id: %r" % identifier)
    return ids


def _record(root, category, name, identifier, which):
    folder = os.path.join(root, "raw_annotated", name, identifier)
    program_path = os.path.join(folder, "cad.h5")
    if not os.path.isfile(program_path):
        raise DatasetError(program_path, "missing (object %s is listed in the %s split)" % (identifier, which))
    mesh = os.path.join(folder, "raw.obj")
    image = os.path.join(root, "blender_renderings", identifier + ".png")
    return Record(identifier, category, which, "official", _symmetry(root, identifier), program_path,
                  mesh_path=mesh if os.path.isfile(mesh) else None,
                  images=(image,) if os.path.isfile(image) else ())


def _symmetry(root, identifier):
    path = os.path.join(root, "sym_labels", identifier + ".txt")
    try:
        with open(path, encoding="utf-8") as f:
            code = f.read().strip()
    except OSError as e:
        raise DatasetError(path, "cannot read the symmetry label (%s)" % (e.strerror or e)) from None
    if code not in SYMMETRY_CODES:
        raise DatasetError(path, "symmetry label must be 1 (rotational), 2 (reflection) or 3 (none), got %r" % code[:20])
    return SYMMETRY_CODES[code]
