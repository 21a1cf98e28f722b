"""The report's figures, drawn with PIL (and the product's renderer for the shapes):
a qualitative grid (input | ground truth | predictions, a few objects per category) and
one CD histogram per method."""

import os

import numpy as np

from freecad_img2cad import files, program

from .. import scoring
from . import methods

TILE = 160
GRID_METHODS = ("img2cad", "img2cad-fit", "img2cad-gt", "retrieval", "template")
HIST_BINS = 20
PANEL = (320, 170)


def _save(image, path, **options):
    with files.atomic_path(path) as tmp:
        image.save(tmp, **options)


def _tile(array):
    from PIL import Image

    return Image.fromarray(np.asarray(array)).convert("RGB").resize((TILE, TILE), Image.BILINEAR)


def _render(prog):
    from .. import render

    return _tile(render.render_image(scoring.mesh_of(prog), size=(TILE * 2, TILE * 2)))


def grid(results, records_by_id, path):
    """Rows: objects whose programs were kept; columns: input, ground truth, GRID_METHODS present."""
    from PIL import Image, ImageDraw

    shown = [r for r in results if r["programs"]]
    columns = [m for m in GRID_METHODS if any(m in r["programs"] for r in shown)]
    if not shown:
        return False
    caption = 14
    sheet = Image.new("RGB", ((2 + len(columns)) * TILE, caption + len(shown) * TILE), "white")
    draw = ImageDraw.Draw(sheet)
    for k, title in enumerate(["input", "ground truth"] + columns):
        draw.text((k * TILE + 4, 1), title, fill=(0, 0, 0))
    for row, result in enumerate(shown):
        record = records_by_id[result["id"]]
        y = caption + row * TILE
        sheet.paste(_tile(record.image(0)), (0, y))
        sheet.paste(_render(record.program()), (TILE, y))
        draw.text((TILE + 4, y + 2), result["id"], fill=(90, 90, 90))
        for k, method in enumerate(columns):
            data = result["programs"].get(method)
            if data is not None and result["rows"][method]["frontal"].get("ok"):
                sheet.paste(_render(program.from_dict(data)), ((2 + k) * TILE, y))
                draw.text(((2 + k) * TILE + 4, y + TILE - 14), "CD %.3f" % result["rows"][method]["frontal"]["cd"],
                          fill=(0, 0, 0))
            elif data is not None:
                draw.text(((2 + k) * TILE + 4, y + TILE // 2), "does not build", fill=(200, 0, 0))
            else:
                draw.text(((2 + k) * TILE + 4, y + TILE // 2), "no program", fill=(200, 0, 0))
    _save(sheet, path, format="JPEG", quality=90)
    return True


def histograms(results, path):
    """One panel per method: the distribution of CD (paper) over the built frontal predictions."""
    from PIL import Image, ImageDraw

    values = {}
    for m in methods.METHODS:
        cds = [r["rows"][m]["frontal"]["cd"] for r in results
               if m in r["rows"] and r["rows"][m].get("frontal", {}).get("ok")]
        if cds:
            values[m] = np.array(cds)
    if not values:
        return False
    top = max(float(v.max()) for v in values.values()) * 1.0001
    edges = np.linspace(0.0, top, HIST_BINS + 1)
    cols = 2
    rows = (len(values) + cols - 1) // cols
    w, h = PANEL
    sheet = Image.new("RGB", (cols * w, rows * h), "white")
    draw = ImageDraw.Draw(sheet)
    for k, (m, cds) in enumerate(values.items()):
        x0, y0 = (k % cols) * w, (k // cols) * h
        counts, _ = np.histogram(cds, edges)
        left, bottom, plot_w, plot_h = x0 + 30, y0 + h - 22, w - 45, h - 50
        draw.text((x0 + 8, y0 + 4), "%s: n=%d, mean %.3f, median %.3f" % (m, len(cds), cds.mean(), np.median(cds)),
                  fill=(0, 0, 0))
        bar = plot_w / HIST_BINS
        for b, c in enumerate(counts):
            if c:
                height = plot_h * c / counts.max()
                draw.rectangle([left + b * bar, bottom - height, left + (b + 1) * bar - 1, bottom], fill=(70, 110, 170))
        draw.line([left, bottom, left + plot_w, bottom], fill=(0, 0, 0))
        draw.text((left - 4, bottom + 4), "0", fill=(0, 0, 0))
        draw.text((left + plot_w - 30, bottom + 4), "%.2f" % top, fill=(0, 0, 0))
        draw.text((x0 + 4, bottom - plot_h), str(int(counts.max())), fill=(0, 0, 0))
    _save(sheet, path, format="PNG")
    return True


def write(results, records_by_id, out_dir):
    """Both figures into out_dir; returns the names of those written."""
    written = []
    if grid(results, records_by_id, os.path.join(out_dir, "grid.jpg")):
        written.append("grid.jpg")
    if histograms(results, os.path.join(out_dir, "cd_histograms.png")):
        written.append("cd_histograms.png")
    return written
