"""Structure of predicted programs before and after regularising (freecad_img2cad.regularise):
formula cells, floating parts, and the mask IoU, for the demo photos and generated test views.

    .venv/bin/python benchmarks/bench_regularise.py [-n 3] [--threads 2]

Each input goes through `pipeline.predict` with the default options but regularising off; the
best candidate is then regularised as the pipeline does (`pipeline.regularised`, which scores
the IoU again from the fitted camera). Formulas: cells `parameters.plan` makes formulas, with
the contacts of `attachments.derive`; floating: parts outside the floor's piece
(`regularise.floating`, boxes of the extrusions within 0.5 mm); unattached: parts in no derived
attachment. Inputs: the demo photos (examples/images) and one rendered view of the first n
generated objects per category (`data.sample.generate`, seeds 0..n-1). Prints a Markdown table.
"""

import argparse
import os
import sys

import torch

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO not in sys.path:
    sys.path.insert(0, REPO)

from freecad_img2cad import attachments, parameters, regularise  # noqa: E402
from img2cad import pipeline  # noqa: E402
from img2cad.data import sample  # noqa: E402
from img2cad.fit import fitting  # noqa: E402
from img2cad.server import images, preprocess  # noqa: E402
from img2cad.server import pipeline as server_pipeline  # noqa: E402

PHOTOS = (("chair", "chair.jpg"), ("table", "table.jpg"), ("storagefurniture", "cabinet.jpg"))


def structure_counts(prog):
    """(formula cells, cells, floating parts, unattached parts) of a program."""
    found = attachments.derive(prog)
    plan = parameters.plan(prog, contacts=found)
    cells = [c for p in plan.parts for c in p.cells]
    held = {a.part for a in found} | {s.part for a in found for s in a.on}
    return (sum(1 for c in cells if c.formula), len(cells), len(regularise.floating(prog)),
            sum(1 for p in prog.parts if p.name not in held))


def inputs(n):
    """(name, category, image, mask): the demo photos, then rendered generated objects."""
    for category, name in PHOTOS:
        rgb, alpha = images.load(os.path.join(REPO, "examples", "images", name), name)
        prepared = preprocess.prepare(rgb, alpha)
        yield name, category, prepared.image, prepared.mask
    for category in ("chair", "table", "storagefurniture"):
        for seed in range(n):
            view = sample.generate(category, seed, views=1, size=256).views[0]
            yield "%s seed %d" % (category, seed), category, view.image, view.mask


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("-n", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    models = pipeline.Models(server_pipeline.predictor_loader(None), server_pipeline.assembler_loader(None))
    print("| input | source | formulas / cells | floating | unattached | copies, values, gaps | IoU | status |")
    print("|---|---|---|---|---|---|---|---|")
    for name, category, image, mask in inputs(args.n):
        ranked, _ = pipeline.predict(models, image, mask, pipeline.Options(category=category, regularise=False))
        best = ranked[0]
        before = structure_counts(best.program)
        record = pipeline.regularised(best, fitting.target(mask)).program.metadata["regularised"]
        after = structure_counts(best.program)
        print("| %s | %s | %d → %d / %d | %d → %d | %d → %d | %d, %d, %d | %s → %s | %s |" % (
            name, best.source, before[0], after[0], after[1], before[2], after[2], before[3], after[3],
            record["copies"], record["values"], record["gaps"], record.get("iou_before", "–"),
            record.get("iou", "–"), record["status"]), flush=True)


if __name__ == "__main__":
    main()
