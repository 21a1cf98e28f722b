"""A generated dataset on disk, and the `Record` interface every dataset is read through.

Layout of DIR (one category per folder):
    dataset.json         what was asked for (category, seed, views, size, points, style mix, style
                         set, cluttered views) and the generator version: a rerun with other
                         settings, or after the generator changed, is refused instead of mixing
                         two datasets
    <id>/                one sample per folder, see sample.write; complete or absent
    manifest.json        every sample's summary and split, the split lists and the statistics
    statistics.json      the statistics alone
    contact_sheet.jpg    frontal and arbitrary views of the first samples

Splits are by object and fixed by the sample id alone (a hash), so they do not move when
a dataset grows, and the test split never depends on what else was generated. The
test split is for the final benchmark only; model selection uses val.
"""

import hashlib
import json
import os
import statistics as stats
from dataclasses import dataclass
from typing import Optional

import numpy as np

from freecad_img2cad import files, program, structure

FORMAT = "img2cad-dataset"
VERSION = 1
CONFIG_FILE = "dataset.json"
MANIFEST_FILE = "manifest.json"
STATISTICS_FILE = "statistics.json"
CONTACT_SHEET = "contact_sheet.jpg"
SPLITS = (("train", 0.8), ("val", 0.1), ("test", 0.1))
SETTINGS = ("category", "seed", "views", "size", "points", "generator", "mix", "styles", "cluttered")
# What a dataset.json written before a setting existed meant by it (so such folders still resume).
SETTING_DEFAULTS = {"mix": "default", "styles": "all", "cluttered": 0}
# Styles that nothing built from generated data may see (the retrieval library, and every model
# trained from now on), so that the benchmark measures shapes beyond what training saw: the
# "held-out-style" split of `img2cad evaluate --styles heldout`.
HELDOUT_STYLES = {"chair": ("bench", "bar_stool"), "table": ("pedestal",), "storagefurniture": ("open_shelving",)}


class DatasetError(ValueError):
    """A dataset folder or file is unusable: `path` says which, `reason` why."""

    def __init__(self, path, reason):
        self.path = path
        self.reason = reason
        super().__init__("%s: %s" % (path, reason))


def sample_id(category, seed, index):
    return "%s-s%d-%06d" % (category, seed, index)


def split_of(identifier):
    """train, val or test: a fixed function of the object's id."""
    u = int.from_bytes(hashlib.sha256(("split:" + identifier).encode("utf-8")).digest()[:8], "big") / 2.0 ** 64
    edge = 0.0
    for name, share in SPLITS:
        edge += share
        if u < edge:
            return name
    return SPLITS[-1][0]


def write_json(path, data):
    files.write_text(path, json.dumps(data, indent=1) + "\n")


def read_json(path):
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except OSError as e:
        raise DatasetError(path, "cannot read (%s)" % (e.strerror or e)) from None
    except ValueError as e:
        raise DatasetError(path, "not valid JSON (%s)" % e) from None


def setting(settings, key):
    """A dataset setting, with its default for folders made before the setting existed."""
    return settings.get(key, SETTING_DEFAULTS.get(key))


def check_settings(root, settings):
    """Record the settings of a new dataset, or refuse settings that differ from the existing ones."""
    path = os.path.join(root, CONFIG_FILE)
    wanted = {"format": FORMAT, "version": VERSION, **settings}
    if not os.path.exists(path):
        write_json(path, wanted)
        return
    have = read_json(path)
    for key in ("format", "version") + SETTINGS:
        if setting(have, key) != setting(wanted, key):
            raise DatasetError(path, "this folder holds a dataset made with %s=%r, not %r; use another --out"
                               % (key, setting(have, key), setting(wanted, key)))


def finished_sample(root, identifier):
    """The summary of a complete sample folder, or None when the sample is still to be made."""
    path = os.path.join(root, identifier, "sample.json")
    return read_json(path) if os.path.exists(path) else None


# ----------------------------------------------------------------------------- manifest and statistics


def manifest(settings, summaries):
    samples = _with_splits(summaries)
    splits = {name: [s["id"] for s in samples if s["split"] == name] for name, _ in SPLITS}
    return {"format": FORMAT, "version": VERSION, **settings, "n": len(samples), "splits": splits,
            "statistics": statistics(settings["category"], samples), "samples": samples}


def statistics(category, samples):
    """Part counts, label frequencies, symmetry kinds, cuts and structure diversity."""
    n = len(samples)
    parts = [s["parts"] for s in samples]
    labels = {label: {"objects": 0, "instances": 0} for label in program.VOCABULARY[category]}
    symmetry, orders, styles, histogram = {}, {}, {}, {}
    for s in samples:
        for label, count in s["labels"].items():
            labels[label]["objects"] += 1
            labels[label]["instances"] += count
        kind = s["symmetry"]["type"]
        symmetry[kind] = symmetry.get(kind, 0) + 1
        if kind == "rotational":
            orders[str(s["symmetry"]["order"])] = orders.get(str(s["symmetry"]["order"]), 0) + 1
        styles[s["style"]] = styles.get(s["style"], 0) + 1
        histogram[str(s["parts"])] = histogram.get(str(s["parts"]), 0) + 1
    distinct = len({s["structure_sha1"] for s in samples})
    with_cuts = sum(1 for s in samples if s["cuts"])
    return {
        "samples": n,
        "splits": {name: sum(1 for s in samples if split_of(s["id"]) == name) for name, _ in SPLITS},
        "styles": dict(sorted(styles.items())),
        "parts": {"min": min(parts, default=0), "mean": round(stats.fmean(parts), 2) if parts else 0.0,
                  "max": max(parts, default=0), "histogram": dict(sorted(histogram.items(), key=lambda kv: int(kv[0])))},
        "labels": labels,
        "missing_labels": [label for label, c in labels.items() if not c["objects"]],
        "symmetry": dict(sorted(symmetry.items())), "rotational_orders": dict(sorted(orders.items(), key=lambda kv: int(kv[0]))),
        "objects_with_cuts": with_cuts, "cut_fraction": round(with_cuts / n, 4) if n else 0.0,
        "distinct_structures": distinct, "structure_diversity": round(distinct / n, 4) if n else 0.0,
        "regenerated": sum(1 for s in samples if s["attempt"]),
    }


def contact_sheet(root, samples, path, count=24, tile=160, columns=4):
    """A JPEG grid of the first `count` samples: for each, its first two views side by side and its style."""
    from PIL import Image, ImageDraw

    shown = [s for s in samples if s["views"]][:count]
    if not shown:
        return False
    rows = (len(shown) + columns - 1) // columns
    caption = 16
    sheet = Image.new("RGB", (columns * 2 * tile, rows * (tile + caption)), "white")
    draw = ImageDraw.Draw(sheet)
    for k, s in enumerate(shown):
        x, y = (k % columns) * 2 * tile, (k // columns) * (tile + caption)
        for j, view in enumerate(s["views"][:2]):
            with Image.open(os.path.join(root, s["id"], view["image"])) as im:
                sheet.paste(im.convert("RGB").resize((tile, tile), Image.BILINEAR), (x + j * tile, y))
        draw.text((x + 4, y + tile + 2), "%s  %s" % (s["style"], s["id"].rsplit("-", 1)[-1]), fill=(0, 0, 0))
    with files.atomic_path(path) as tmp:
        sheet.save(tmp, format="JPEG", quality=85)
    return True


# ----------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class Record:
    """One object of any dataset (ours or the official Img2CAD layout) and where its files are.

    Paths that a dataset lacks are None or empty; `program()` reads .img2cad.json or cad.h5."""

    id: str
    category: str
    split: str
    style: str
    symmetry: str  # none, reflection or rotational
    program_path: str
    structure_path: Optional[str] = None
    mesh_path: Optional[str] = None  # mesh.npz (with face parts) or an .obj
    points_path: Optional[str] = None
    images: tuple = ()
    masks: tuple = ()
    cameras: tuple = ()

    def program(self):
        if self.program_path.endswith(".h5"):
            from .. import deepcad_h5

            return deepcad_h5.read(self.program_path, self.category)
        return program.load(self.program_path)

    def structure(self):
        """The stage-1 target text."""
        if self.structure_path:
            with open(self.structure_path, encoding="utf-8") as f:
                return f.read()
        return structure.to_text(structure.structure_of(self.program()))

    def mesh(self):
        """(trimesh.Trimesh, part index per face or None)."""
        import trimesh

        if self.mesh_path.endswith(".npz"):
            with np.load(self.mesh_path) as z:
                return trimesh.Trimesh(z["vertices"], z["faces"], process=False), z["face_parts"]
        return trimesh.load(self.mesh_path, force="mesh", process=False), None

    def points(self):
        """dict of points, normals, part_ids, label_ids, vocabulary; None when the dataset has none."""
        if not self.points_path:
            return None
        with np.load(self.points_path) as z:
            return {k: z[k] for k in z.files}

    def image(self, k=0):
        """(H, W, 3) uint8 RGB; a transparent background becomes white."""
        from PIL import Image

        with Image.open(self.images[k]) as im:
            if "A" in im.getbands():
                white = Image.new("RGBA", im.size, "white")
                return np.asarray(Image.alpha_composite(white, im.convert("RGBA")).convert("RGB"))
            return np.asarray(im.convert("RGB"))

    def mask(self, k=0):
        """(H, W) bool object mask: our mask file, else the image's alpha channel, else None."""
        from PIL import Image

        if self.masks:
            with Image.open(self.masks[k]) as im:
                return np.asarray(im.convert("L")) >= 128
        with Image.open(self.images[k]) as im:
            return np.asarray(im.getchannel("A")) >= 128 if "A" in im.getbands() else None

    def camera(self, k=0):
        return read_json(self.cameras[k])["camera"] if self.cameras else None

    def look(self, k=0):
        """The renderer's randomised choices for view k (background, materials, faults); {} if unknown."""
        return read_json(self.cameras[k]).get("look", {}) if self.cameras else {}


def is_heldout(record):
    return record.style in HELDOUT_STYLES.get(record.category, ())


def wanted_style(record, styles):
    """Whether a record is in a style selection: "all", "training" (every style but the held-out
    ones: what training and its val selection see) or "heldout"."""
    return styles == "all" or is_heldout(record) == (styles == "heldout")


def records(root, split=None, finished=False):
    """The Records of a generated dataset (from its manifest), optionally one split only.

    `finished`: a dataset still being made in shards has no manifest yet; take its finished
    samples instead (each in the split its id gives, as the manifest will say)."""
    if split is not None and split not in dict(SPLITS):
        raise DatasetError(root, "unknown split %r (expected one of: %s)" % (split, ", ".join(dict(SPLITS))))
    out = []
    for s in _finished_samples(root) if finished else _manifest_samples(root):
        if split is not None and s["split"] != split:
            continue
        folder = os.path.join(root, s["id"])
        out.append(Record(
            s["id"], s["category"], s["split"], s["style"], s["symmetry"]["type"],
            os.path.join(folder, "program" + program.SUFFIX), os.path.join(folder, "structure.txt"),
            os.path.join(folder, "mesh.npz"), os.path.join(folder, "points.npz"),
            tuple(os.path.join(folder, v["image"]) for v in s["views"]),
            tuple(os.path.join(folder, v["mask"]) for v in s["views"]),
            tuple(os.path.join(folder, v["camera"]) for v in s["views"])))
    return out


def _manifest_samples(root):
    data = read_json(os.path.join(root, MANIFEST_FILE))
    if data.get("format") != FORMAT:
        raise DatasetError(os.path.join(root, MANIFEST_FILE), "not an img2cad dataset manifest")
    return data["samples"]


def _finished_samples(root):
    """Sample summaries of the complete sample folders under `root` (by id), with their splits."""
    read_json(os.path.join(root, CONFIG_FILE))  # a generated dataset, or a DatasetError naming the file
    names = sorted(n for n in os.listdir(root) if not n.startswith(".") and os.path.isdir(os.path.join(root, n)))
    done = (finished_sample(root, n) for n in names)
    return _with_splits(s for s in done if s is not None)


def _with_splits(summaries):
    """Sample summaries with the split each one's id puts it in."""
    return [dict(s, split=split_of(s["id"])) for s in summaries]
