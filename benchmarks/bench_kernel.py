"""CadQuery kernel speed on the example programs; prints a Markdown table.

    .venv/bin/python benchmarks/bench_kernel.py [--runs N] [--sandbox-runs M]

Each stage is timed separately, median of N runs in this process: build (every
part's extrusions and booleans, the union, validity and volume checks), mesh
(tessellation with part ids and weld, after dropping the cached triangulation), STL / STEP writing, PNG render (a new
offscreen plotter each time). The sandbox columns are a whole sandboxed build
(STL + STEP) in a fresh child (process start and imports included, median of M runs)
and in one warm `sandbox.Worker` child (median of N runs).
"""

import argparse
import glob
import os
import statistics
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO not in sys.path:
    sys.path.insert(0, REPO)

from OCP.BRepTools import BRepTools  # noqa: E402

from freecad_img2cad import program  # noqa: E402
from img2cad import kernel, meshes, render, sandbox  # noqa: E402


def median_seconds(fn, runs):
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def remeshed(built):
    """Tessellate again from scratch: OCCT keeps a triangulation and would reuse it."""
    BRepTools.Clean_s(built.solid.wrapped)
    return meshes.tessellate(built)


def bench(path, runs, sandbox_runs, folder, worker):
    prog = program.load(path)
    stem = program.stem(path)
    built = kernel.build(prog)
    part_mesh = meshes.tessellate(built)
    row = {
        "example": stem,
        "parts": len(prog.parts),
        "faces": len(built.solid.Faces()),
        "triangles": len(part_mesh.mesh.faces),
        "build": median_seconds(lambda: kernel.build(prog), runs),
        "mesh": median_seconds(lambda: remeshed(built), runs),
        "stl": median_seconds(lambda: meshes.write_stl(part_mesh, os.path.join(folder, stem + ".stl")), runs),
        "step": median_seconds(lambda: meshes.write_step(built, os.path.join(folder, stem + ".step"), stem), runs),
        "png": median_seconds(lambda: render.render_png(part_mesh, os.path.join(folder, stem + ".png")), runs),
        "sandbox": median_seconds(
            lambda: sandbox.build_files(prog, ["stl", "step"], folder, stem, timeout=120), sandbox_runs),
        "warm": median_seconds(lambda: worker.build_files(prog, ["stl", "step"], folder, stem, timeout=120), runs),
    }
    return row


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--sandbox-runs", type=int, default=3)
    args = parser.parse_args()
    paths = sorted(glob.glob(os.path.join(REPO, "examples", "*" + program.SUFFIX)))
    with tempfile.TemporaryDirectory() as folder:
        render.render_image(meshes.tessellate(kernel.build(program.load(paths[0]))), (64, 64))  # GL warm-up
        with sandbox.Worker() as worker:
            rows = [bench(p, args.runs, args.sandbox_runs, folder, worker) for p in paths]
    print("| example | parts | B-rep faces | triangles | build ms | mesh ms | STL ms | STEP ms | PNG ms "
          "| fresh sandbox STL+STEP s | warm sandbox STL+STEP s | fresh / warm |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print("| %s | %d | %d | %d | %.0f | %.0f | %.1f | %.0f | %.0f | %.2f | %.2f | %.1f× |" % (
            r["example"], r["parts"], r["faces"], r["triangles"], 1000 * r["build"], 1000 * r["mesh"],
            1000 * r["stl"], 1000 * r["step"], 1000 * r["png"], r["sandbox"], r["warm"], r["sandbox"] / r["warm"]))
    print("\nmedian of %d runs (sandbox: %d), Python %s, %d CPU(s)"
          % (args.runs, args.sandbox_runs, sys.version.split()[0], os.cpu_count() or 0))


if __name__ == "__main__":
    main()
