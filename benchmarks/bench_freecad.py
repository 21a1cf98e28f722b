"""FreeCAD builder timings on a generated 20-part x 3-extrusion program (run under freecadcmd).

    FREECAD_USER_HOME=$(mktemp -d) IMG2CAD_BENCH_RUNS=5 freecadcmd benchmarks/bench_freecad.py

Prints a Markdown table of medians over the runs to stderr (FreeCAD's recompute
progress goes to stdout). Each run builds into a fresh document.
"""

import os
import statistics
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import FreeCAD as App  # noqa: E402

from freecad_img2cad import builder, program, provenance, readback  # noqa: E402

PARTS = 20


def rounded_rect(w, h, r):
    """A counter-clockwise w x h rectangle centred on the origin with corner arcs of radius r."""
    x, y = w / 2, h / 2
    corners = [((x - r, -y), (x, -y + r)), ((x, y - r), (x - r, y)), ((-x + r, y), (-x, y - r)),
               ((-x, -y + r), (-x + r, -y))]
    curves = []
    for line_end, arc_end in corners:
        curves += [{"type": "line", "end": list(line_end)}, {"type": "arc", "end": list(arc_end), "sweep": 90.0}]
    return {"start": [-x + r, -y], "curves": curves}


def generated_program():
    """20 posts on a grid, each a rounded block, a rounded cap joined on top and a round hole cut through."""
    parts = []
    for k in range(PARTS):
        origin = [(k % 5) * 200.0 - 400.0, (k // 5) * 200.0 - 300.0, 0.0]
        cap = [origin[0], origin[1], 300.0]
        parts.append({"label": "leg", "instance": k, "extrusions": [
            {"plane": {"origin": origin, "rotation": [0, 0, 0]}, "profile": {"outer": rounded_rect(60, 40, 8)},
             "extent": {"type": "one_sided", "distance": 300.0}, "operation": "new"},
            {"plane": {"origin": cap, "rotation": [0, 0, 0]}, "profile": {"outer": rounded_rect(100, 80, 12)},
             "extent": {"type": "one_sided", "distance": 20.0}, "operation": "join"},
            {"plane": {"origin": [origin[0], origin[1], 150.0], "rotation": [0, 90, 0]},
             "profile": {"outer": {"curves": [{"type": "circle", "center": [0, 0], "radius": 10.0}]}},
             "extent": {"type": "symmetric", "distance": 50.0}, "operation": "cut"}]})
    return program.from_dict({"format": program.FORMAT, "version": program.VERSION, "category": "chair",
                              "parts": parts})


def timed(fn):
    start = time.perf_counter()
    result = fn()
    return time.perf_counter() - start, result


def one_run(prog, folder):
    doc = App.newDocument("Img2CADBench")
    marks = {}
    start = time.perf_counter()
    model = builder.build(doc, prog, lambda fraction, message: marks.setdefault(message, time.perf_counter()))
    end = time.perf_counter()
    out = {"build (objects, cells, expressions)": marks["recomputing"] - start,
           "first recompute + state checks": end - marks["recomputing"]}

    def edit(sheet, alias, value):
        sheet.set(alias, value)
        doc.recompute()
        failed = [o.Label for o in model.provenance.Generated if "Invalid" in o.State]
        if failed:
            raise RuntimeError("editing %s.%s broke %s" % (sheet.Name, alias, ", ".join(failed[:5])))

    moved = str(prog.parts[7].extrusions[0].plane.origin[0] + 5)  # leg 7's post moves 5 mm under its cap
    out["one-cell edit of an unlinked part + recompute"] = timed(
        lambda: edit(model.sheets["leg_7"], "leg_7_e0_ox", moved))[0]
    out["one-cell edit of leg_0 (19 linked copies follow) + recompute"] = timed(
        lambda: edit(model.sheets["leg_0"], "leg_0_e0_d1", "310"))[0]
    out["scale edit (whole model) + recompute"] = timed(lambda: edit(model.model_sheet, "scale", "1.1"))[0]
    out["fused shape"] = timed(lambda: builder.fused_shape(model))[0]
    out["read back program"] = timed(lambda: readback.read_program(doc))[0]
    out["STEP export"] = timed(lambda: builder.export_step(model, os.path.join(folder, "bench.step")))[0]
    out["save FCStd"] = timed(lambda: doc.saveAs(os.path.join(folder, "bench.FCStd")))[0]
    counts = {"objects": len(doc.Objects), "sketches": sum(o.TypeId == "Sketcher::SketchObject" for o in doc.Objects),
              "constraints": sum(len(o.Constraints) for o in doc.Objects if o.TypeId == "Sketcher::SketchObject"),
              "cells": len(provenance.bindings(model.provenance)["cells"])}
    App.closeDocument(doc.Name)
    return out, counts


def main():
    runs = int(os.environ.get("IMG2CAD_BENCH_RUNS", "5"))
    prog = generated_program()
    results = []
    with tempfile.TemporaryDirectory() as folder:
        for _ in range(runs):
            timing, counts = one_run(prog, folder)
            results.append(timing)
    err = sys.stderr
    print("FreeCAD %s, %d parts x 3 extrusions (%d objects, %d sketches, %d constraints, %d cells); "
          "median of %d runs" % (".".join(App.Version()[:3]), PARTS, counts["objects"], counts["sketches"],
                                 counts["constraints"], counts["cells"], runs), file=err)
    print("", file=err)
    print("| step | median (s) | min (s) |", file=err)
    print("|---|---|---|", file=err)
    for key in results[0]:
        values = [r[key] for r in results]
        print("| %s | %.3f | %.3f |" % (key, statistics.median(values), min(values)), file=err)
    err.flush()


if __name__ in ("__main__", "bench_freecad"):  # freecadcmd runs a script under its file's name
    code = 0
    try:
        main()
    except Exception:
        import traceback

        traceback.print_exc()
        code = 1
    sys.stderr.flush()
    os._exit(code)
