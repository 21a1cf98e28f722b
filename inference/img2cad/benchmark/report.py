"""results.json (everything, per object too) and README.md (the paper-shaped tables) of a run."""

import json
import os

from freecad_img2cad import files

from ..data.dataset import HELDOUT_STYLES as HELDOUT
from . import methods

CATEGORY_NAMES = {"chair": "Chair", "table": "Table", "storagefurniture": "Storage"}
ABLATION_ROWS = (("flat", "ii"), ("nosem", "iii"), ("regression", "iv"), ("guidance-off", "v"), ("img2cad", "vi"))
MAIN_ROWS = ("retrieval", "retrieval-fit", "library", "template", "template-fit", "img2cad", "img2cad-fit",
             "img2cad-gt", "img2cad-gt-fit", "ground-truth")
CONVENTIONS = """\
Conventions (every row the same; details in `inference/img2cad/benchmark/scoring.py` and `summary.py`):
CD = the paper's Chamfer distance (2048 surface points per mesh, each cloud centred and scaled to unit
max radius on its own, Euclidean nearest-neighbour distances averaged both ways and summed; identical
shapes score ≈ 0.05, the sampling floor: see the ground-truth row), the mean over the objects whose program built, shown with OCC
(the share that built) and the failure count. CD-CR = CAD-Recode's convention (8192 points, unit cube of
the ground truth's box, squared, ×1000), the median. Seg Acc / mIoU (%): 2048 points on the predicted
surface carry the label of their part (as an index into the category's vocabulary); the ground-truth
labelled points give each one the label of its nearest neighbour (both clouds in the CD frame); point
accuracy and per-shape mean IoU over the labels in the ground truth or the prediction;
averaged over all objects, a failure counting 0. #SCC = connected pieces with vertices closer than 0.05
(unit-radius frame) joined; SymChamfer = CD between the prediction and its mirror across x = centre of
its box. Structure exact / part count = share of objects whose chosen structure equals the ground truth
/ has its part count. Seconds = median wall time per object of the method alone (stage 1 + stage 2,
kernel validation included; not the scoring). The paper's figures (CD 0.1174, Acc 86.25, mIoU 75.87 for
Img2CAD, category means) are on real PartNet shapes with a learned segmenter; these are procedural
objects with exact part labels, so compare rows with each other, not with the paper's absolute values."""


def _num(value, fmt="%.4f", scale=1.0):
    return "—" if value is None else fmt % (value * scale)


def _cell(stats, key):
    if stats is None:
        return "—"
    if key in ("seg_acc", "seg_miou", "structure_exact", "part_count", "occ", "fit_iou"):
        return _num(stats[key], "%.2f", 100.0)
    if key == "cd_fail":
        return "%s (%d)" % (_num(stats["cd"]), stats["failures"])
    if key == "scc":
        return _num(stats[key], "%.2f")
    if key in ("seconds", "cd_cadrecode"):
        return _num(stats[key], "%.2f")
    return _num(stats[key])


def _table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _per_category(table, entries, categories, keys, first="Method"):
    """One row per (row label, method, view kind) present, `keys` per category and for the mean."""
    columns = list(categories) + ["mean"]
    header = [first] + ["%s %s" % (CATEGORY_NAMES.get(c, c) if c != "mean" else "Mean", k) for c in columns
                        for k in keys.values()]
    return _table(header, _rows(table, entries, columns, keys))


def _rows(table, entries, columns, keys):
    """The rows of `_per_category` that have at least one value."""
    rows = []
    for label, name, view in entries:
        groups = table.get(name, {}).get(view)
        cells = [_cell(groups.get(c), k) for c in columns for k in keys] if groups is not None else []
        if any(c != "—" for c in cells):
            rows.append([label] + cells)
    return rows


def _frontal(names):
    return [(n, n, "frontal") for n in names]


MAIN_KEYS = {"cd": "CD ↓", "seg_acc": "Acc ↑", "seg_miou": "mIoU ↑"}


def main_table(result):
    """The paper's main table: baselines, Img2CAD and its ground-truth-structure upper bound."""
    return _per_category(result["summary"], _frontal(MAIN_ROWS), result["categories"], MAIN_KEYS)


def markdown(result):
    table, cats = result["summary"], result["categories"]
    present = [n for n in methods.METHODS if n in table]
    parts = [
        "# Benchmark results",
        "Objects: split **%s**, styles **%s** (held-out styles: %s)." % (
            result["split"], result.get("styles", "all"), "; ".join("%s %s" % (c, ", ".join(v)) for c, v in HELDOUT.items())),
        "Made by `img2cad evaluate` on %s (%s) from commit `%s`%s, in %.0f s (%d worker process%s, %d torch "
        "thread%s each)." % (result["date"], result["host"], result["commit"], " with uncommitted changes" if result["dirty"] else "",
                             result["seconds"], result["workers"], "" if result["workers"] == 1 else "es",
                             result["threads"], "" if result["threads"] == 1 else "s"),
        "```\n%s\n```" % result["command"],
        "`bash scripts/benchmark.sh` regenerates the test data (deterministic for its seed) and reruns that command.",
        "Data: " + "; ".join("`%s` (%s, generator seed %s, %d %s objects)" % (d["root"], d["category"], d["seed"], d["objects"], result["split"])
                             for d in result["data"]) + ". Retrieval and template from the train split of: "
        + ", ".join("`%s`" % d for d in result["train_data"]) + ".",
        "Structure source: **%s**; stage 2: %d steps, %d sample(s) per object (the first returned is scored), seed %d."
        % (result["structure"], result["steps"], result["samples"], result["seed"]),
        "Weights: " + ", ".join("%s `%s`" % (k, v) for k, v in sorted(result["weights"].items())) + ".",
    ]
    if result["skipped"]:
        parts.append("Skipped rows: " + "; ".join(result["skipped"]) + ".")
    parts += [
        "## Main results (frontal view)",
        main_table(result),
        "## Failures and CD conventions (frontal view)",
        _per_category(table, _frontal(present), cats, {"cd_fail": "CD (fail)", "cd_cadrecode": "CD-CR", "occ": "OCC %"}),
        "## Ablation (frontal view; rows named after the paper's)",
        _per_category(table, [("%s %s" % (row, n), n, "frontal") for n, row in ABLATION_ROWS], cats, MAIN_KEYS),
        "## Structure (frontal view)",
        _per_category(table, _frontal(present), cats, {"scc": "#SCC ↓", "sym_chamfer": "SymCh ↓"}),
        "Ground-truth SymChamfer: " + ", ".join("%s %.4f" % (c, v) for c, v in result["gt_sym_chamfer"].items()) + ".",
    ]
    accuracy = [("img2cad", "img2cad", "frontal"), ("img2cad, arbitrary view", "img2cad", "arbitrary"),
                ("retrieval", "retrieval", "frontal"), ("template", "template", "frontal")]
    accuracy_keys = {"structure_exact": "exact %", "part_count": "part count %"}
    if _rows(table, accuracy, list(cats) + ["mean"], accuracy_keys):  # none with the ground-truth structure
        parts += ["Structure accuracy of the rows that choose a structure (img2cad: stage 1, whose structure "
                  "guidance-off and the ablations share):", _per_category(table, accuracy, cats, accuracy_keys)]
    views = [("%s, %s" % (name, view), name, view) for name in ("img2cad", "img2cad-fit")
             for view in ("frontal", "arbitrary", "cluttered")]
    parts += [
        "## View robustness (Img2CAD without and with the fit)",
        "Cluttered: the views (frontal or arbitrary) whose photo-like background is a room or clutter, where "
        "the object mask that the fit compares with is hardest to find.",
        _per_category(table, views, cats, dict(MAIN_KEYS, scc="#SCC ↓", fit_iou="mask IoU %"), first="Input"),
        "CD between the frontal and the arbitrary view's predictions of the same object: "
        + ", ".join("%s %s (%d objects)" % (c, _num(v["cd"]), v["objects"]) for c, v in result["view_consistency"].items())
        + ".",
    ]
    parts += ["## Time per object (median seconds)",
              _per_category(table, _frontal(present), cats, {"seconds": "s"}),
              "## Figures",
              "Qualitative grid (input | ground truth | predictions; colours = part labels):\n\n![grid](grid.jpg)",
              "CD (paper convention) per method, frontal view, built objects:\n\n![CD histograms](cd_histograms.png)",
              "## Definitions", CONVENTIONS,
              "Rows: " + "; ".join("`%s` %s" % (n, methods.DESCRIPTIONS[n]) for n in methods.METHODS) + ".",
              "Per-object scores: [results.json](results.json)."]
    return "\n\n".join(parts) + "\n"


def write(result, out_dir):
    files.write_text(os.path.join(out_dir, "results.json"), json.dumps(result, indent=1) + "\n")
    files.write_text(os.path.join(out_dir, "README.md"), markdown(result))
