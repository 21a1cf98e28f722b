"""Speed and accuracy of the program rasterizer (img2cad.fit.raster); prints Markdown tables.

    .venv/bin/python benchmarks/bench_raster.py [--repeats N] [--cameras C] [--objects M]

Speed, on the examples, one thread: Scene.of cold (caches emptied), with one part's extent
changed (what the attribute fit does between evaluations: any part in turn, then only parts
with cuts, which pay for a boolean) and unchanged; rasterize() at
128 px over C changing cameras (masks/s, and with part ids); and one whole render-and-compare
evaluation (camera, mask, IoU) against the point-splat `server.camera.Search.score` it is
meant to replace (its own 96 px). Medians over N repeats, in this process.
Accuracy, with --objects M: IoU at 128 px of the rasterizer's mask against every CadQuery
triangle filled (tests/test_raster.py's reference) on the first M generated objects
(categories in turn, seeds 0, 1, …) from the test's three viewpoints.
"""

import os

for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_name] = "1"  # one core: set before numpy loads

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
for _path in (REPO, os.path.join(REPO, "tests")):
    if _path not in sys.path:
        sys.path.insert(0, _path)

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from test_raster import VIEWS, iou, reference_silhouette  # noqa: E402

from freecad_img2cad import program  # noqa: E402
from img2cad import kernel, meshes  # noqa: E402
from img2cad.data import sample  # noqa: E402
from img2cad.fit import raster  # noqa: E402
from img2cad.server import camera as cameras  # noqa: E402

EXAMPLES = ("office_chair", "chair", "pedestal_table", "cabinet")
SIDE = 128


def median_seconds(fns, repeats):
    """Median seconds of each function, run in turn within every repeat so that a change in
    the machine's load touches them all alike."""
    times = [[] for _ in fns]
    for _ in range(repeats):
        for fn, spent in zip(fns, times):
            start = time.perf_counter()
            fn()
            spent.append(time.perf_counter() - start)
    return [statistics.median(spent) for spent in times]


def viewpoints(count):
    """(azimuth, elevation, fov) spread over the camera search's ranges."""
    rng = np.random.default_rng(0)
    return [(float(a), float(e), float(f)) for a, e, f in
            zip(rng.uniform(-75, 75, count), rng.uniform(0, 48, count), rng.uniform(25, 55, count))]


def with_extent_changed(prog, part_index, factor):
    """The program with the first extrusion of one part extruded `factor` times as far."""
    part = prog.parts[part_index]
    first = part.extrusions[0]
    extent = dataclasses.replace(first.extent, distance=first.extent.distance * factor)
    part = dataclasses.replace(part, extrusions=(dataclasses.replace(first, extent=extent),) + part.extrusions[1:])
    return dataclasses.replace(prog, parts=prog.parts[:part_index] + (part,) + prog.parts[part_index + 1:])


def empty_caches():
    raster._part_mesh.cache_clear()
    raster._profile_prism.cache_clear()


def bench_speed(name, repeats, count):
    prog = program.load(os.path.join(REPO, "examples", name + program.SUFFIX))
    part_mesh = meshes.tessellate(kernel.build(prog))
    with_cuts = [i for i, p in enumerate(prog.parts) if any(e.operation == "cut" for e in p.extrusions)]
    changes = iter(range(1, 10 ** 6))

    def changed(parts):
        k = next(changes)
        raster.Scene.of(with_extent_changed(prog, parts[k % len(parts)], 1.0 + 1e-4 * k))

    scene = raster.Scene.of(prog)
    centre, radius = cameras.sphere(scene.vertices)
    views = viewpoints(count)
    cams = [cameras.camera(centre, radius, a, e, f, SIDE) for a, e, f in views]
    search = cameras.Search(part_mesh.mesh, raster.rasterize(scene, cams[0], side=512))  # a 512 px "photo"
    target = raster.rasterize(scene, cams[0])

    def evaluations():
        for a, e, f in views:
            iou(raster.rasterize(scene, cameras.camera(centre, radius, a, e, f, SIDE)), target)

    scene_times = median_seconds([lambda: (empty_caches(), raster.Scene.of(prog)),
                                  lambda: changed(range(len(prog.parts))),
                                  (lambda: changed(with_cuts)) if with_cuts else (lambda: None),
                                  lambda: raster.Scene.of(prog)], repeats * 10)
    raster_times = median_seconds([lambda: [raster.rasterize(scene, c) for c in cams],
                                   lambda: [raster.rasterize(scene, c, part_ids=True) for c in cams],
                                   evaluations,
                                   lambda: [search.score(a, e, f) for a, e, f in views]], repeats)
    return {"example": name, "parts": len(prog.parts), "cut parts": len(with_cuts), "triangles": len(scene.triangles),
            "cold": scene_times[0], "changed": scene_times[1], "cut changed": scene_times[2] if with_cuts else None,
            "unchanged": scene_times[3], **dict(zip(("masks", "ids", "ours", "splat"), [count / t for t in raster_times]))}


def bench_iou(objects):
    """IoU of every object and view against the CadQuery mesh, and the worst case."""
    rows = []
    for k in range(objects):
        category, seed = program.CATEGORIES[k % 3], k // 3
        _, _, prog, part_mesh, _ = sample.valid_object(category, seed)
        scene = raster.Scene.of(prog)
        centre, radius = cameras.sphere(part_mesh.mesh.vertices)
        for azimuth, elevation in VIEWS:
            camera = cameras.camera(centre, radius, azimuth, elevation, 40.0, SIDE)
            rows.append((iou(raster.rasterize(scene, camera), reference_silhouette(part_mesh.mesh, camera)),
                         category, seed, azimuth, elevation))
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--cameras", type=int, default=200)
    parser.add_argument("--objects", type=int, default=0)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    rows = [bench_speed(name, args.repeats, args.cameras) for name in EXAMPLES]
    print("| example | parts | parts with cuts | triangles | Scene.of cold ms | one part changed ms "
          "| a part with cuts changed ms | unchanged ms | masks/s | masks + part ids/s "
          "| evaluations/s (camera, mask, IoU) | point splat Search.score/s | ratio |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        cut = "–" if r["cut changed"] is None else "%.2f" % (1000 * r["cut changed"])
        print("| %s | %d | %d | %d | %.2f | %.2f | %s | %.3f | %.0f | %.0f | %.0f | %.0f | %.1f× |" % (
            r["example"], r["parts"], r["cut parts"], r["triangles"], 1000 * r["cold"], 1000 * r["changed"], cut,
            1000 * r["unchanged"], r["masks"], r["ids"], r["ours"], r["splat"], r["ours"] / r["splat"]))
    print("\n%d cameras, median of %d repeats (Scene.of: %d), %d px (Search.score: %d px), one thread, Python %s, %d CPU(s)"
          % (args.cameras, args.repeats, 10 * args.repeats, SIDE, cameras.SEARCH_SIDE, sys.version.split()[0], os.cpu_count() or 0))
    if args.objects:
        scores = bench_iou(args.objects)
        values = [s[0] for s in scores]
        worst = min(scores)
        print("\n%d generated objects x %d views at %d px: IoU min %.4f, median %.4f, mean %.4f, "
              "below 0.99: %d; worst: %s seed %d, azimuth %g, elevation %g"
              % (args.objects, len(VIEWS), SIDE, min(values), statistics.median(values), statistics.mean(values),
                 sum(v < 0.99 for v in values), *worst[1:]))


if __name__ == "__main__":
    main()
