"""Per-category and mean statistics of the per-object scores.

Per (method, view kind, category): CD (paper) is the mean over the objects whose program
built, always shown with OCC (the share that built) and the failure count; CD (CAD-Recode)
is the median over the same objects; Seg Acc / mIoU are means over ALL objects, a failure
scoring 0 (stricter than the paper, which scores a failure's random points); #SCC and
SymChamfer are means over the built objects; structure exact / part count are rates over all
objects for the methods that choose a structure; seconds is the median time per object;
fit IoU is the median mask IoU of the kept candidate against the photo's mask (fitted rows).
The "mean" column averages the categories' values (the paper's category mean) and exists only
when every category has a value.
"""

import statistics

import numpy as np

MEANS_OVER_BUILT = ("cd", "scc", "sym_chamfer")
MEANS_OVER_ALL = ("seg_acc", "seg_miou")
RATES = ("structure_exact", "part_count")
NUMBERS = ("occ", "cd", "cd_cadrecode", "seg_acc", "seg_miou", "scc", "sym_chamfer") + RATES + ("seconds", "fit_iou")


def group_stats(rows):
    built = [r for r in rows if r["ok"]]
    out = {"objects": len(rows), "failures": len(rows) - len(built), "occ": len(built) / len(rows)}
    for key in MEANS_OVER_BUILT:
        out[key] = float(np.mean([r[key] for r in built])) if built else None
    out["cd_cadrecode"] = float(statistics.median(r["cd_cadrecode"] for r in built)) if built else None
    for key in MEANS_OVER_ALL:
        out[key] = float(np.mean([r[key] if r["ok"] else 0.0 for r in rows]))
    for key in RATES:
        known = [r[key] for r in rows if key in r]
        out[key] = sum(known) / len(known) if known else None
    out["seconds"] = float(statistics.median(r["seconds"] for r in rows))
    fitted = [r["fit_iou"] for r in rows if "fit_iou" in r]
    out["fit_iou"] = float(statistics.median(fitted)) if fitted else None
    return out


def category_mean(per_category, categories):
    """Mean of the categories' values; None for a number some category lacks."""
    groups = [per_category.get(c) for c in categories]
    if any(g is None for g in groups):
        return None
    out = {"objects": sum(g["objects"] for g in groups), "failures": sum(g["failures"] for g in groups)}
    for key in NUMBERS:
        values = [g[key] for g in groups]
        out[key] = None if any(v is None for v in values) else float(np.mean(values))
    return out


def summarise(results, method_names, categories):
    """{method: {view kind: {category: stats, "mean": stats or None}}} of the rows present."""
    table = {}
    for method in method_names:
        views = {}
        for result in results:
            for view, row in result["rows"].get(method, {}).items():
                views.setdefault(view, {}).setdefault(result["category"], []).append(row)
        for view, by_cat in views.items():
            per = {c: group_stats(by_cat[c]) for c in categories if c in by_cat}
            per["mean"] = category_mean(per, categories)
            table.setdefault(method, {})[view] = per
    return table


def view_consistency(results, categories):
    """Per category and mean: CD between the frontal and the arbitrary view's Img2CAD predictions."""
    out = {}
    for c in categories:
        values = [r["view_cd"] for r in results if r["category"] == c and "view_cd" in r]
        out[c] = {"objects": len(values), "cd": float(np.mean(values)) if values else None}
    present = [out[c]["cd"] for c in categories]
    out["mean"] = {"objects": sum(out[c]["objects"] for c in categories),
                   "cd": None if any(v is None for v in present) else float(np.mean(present))}
    return out


def ground_truth_symmetry(results, categories):
    """SymChamfer of the ground-truth meshes: the floor the methods' SymChamfer is read against."""
    out = {c: float(np.mean([r["gt_sym_chamfer"] for r in results if r["category"] == c])) for c in categories}
    out["mean"] = float(np.mean([out[c] for c in categories]))
    return out
