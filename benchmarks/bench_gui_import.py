"""Import and edit timings, FreeCAD GUI (under Xvfb) against headless freecadcmd (issue 18).

    python3 benchmarks/bench_gui_import.py [--runs 5] [--profile]

Runs this same file inside `freecadcmd` and inside `xvfb-run freecad` (worker mode, chosen by
IMG2CAD_BENCH_RESULT in the environment) and prints, per example, the median seconds of:
  import  commands.import_program (build + recompute, one transaction), fresh document each run
  shown   import + fit_view + the events that draw it (GUI only)
  edit    chair seat_height +50 and recompute (then set back)
--profile adds a cProfile of one GUI chair import (top functions by cumulative time).
Needs FREECAD_USER_HOME with the checkout linked as Mod/Img2CAD (a scratch one is made if unset).
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

EXAMPLES = ("chair", "office_chair", "pedestal_table", "cabinet")


# ----------------------------------------------------------------------------- worker (inside FreeCAD)


def timed(call):
    started = time.perf_counter()
    call()
    return time.perf_counter() - started


def import_once(name, gui):
    """Seconds to import `name` into a fresh document (and to show it, in the GUI); the document."""
    import FreeCAD
    from freecad_img2cad import commands

    path = os.path.join(os.environ["IMG2CAD_REPO"], "examples", name + ".img2cad.json")
    doc = FreeCAD.newDocument(name)
    seconds = {"import": timed(lambda: commands.import_program(doc, path))}
    if gui:
        from PySide import QtGui
        seconds["shown"] = seconds["import"] + timed(lambda: (commands.fit_view(doc), QtGui.QApplication.processEvents()))
    return seconds, doc


def edit_once(doc):
    """Seconds for one semantic edit (chair seat_height +50) and its recompute; then set back."""
    from freecad_img2cad import builder

    sheet = builder.find_model(doc).model_sheet
    value = sheet.get("seat_height")

    def edit():
        sheet.set("seat_height", "%r" % (value + 50))
        doc.recompute()
    seconds = timed(edit)
    sheet.set("seat_height", "%r" % value)
    doc.recompute()
    return seconds


def profile_chair():
    import cProfile
    import io
    import pstats

    profiler = cProfile.Profile()
    profiler.enable()
    _, doc = import_once("chair", gui=True)
    profiler.disable()
    import FreeCAD
    FreeCAD.closeDocument(doc.Name)
    text = io.StringIO()
    pstats.Stats(profiler, stream=text).sort_stats("cumulative").print_stats(30)
    return text.getvalue()


def worker():
    import FreeCAD

    gui = bool(FreeCAD.GuiUp)
    runs = int(os.environ.get("IMG2CAD_BENCH_RUNS", "5"))
    found = {"gui": gui, "examples": {}, "edit": []}
    if gui:
        import FreeCADGui
        FreeCADGui.activateWorkbench("Img2CADWorkbench")
    import_once("chair", gui)  # warm-up: module imports, first document
    for name in EXAMPLES:
        rows = found["examples"][name] = []
        for _ in range(runs):
            seconds, doc = import_once(name, gui)
            if name == "chair":
                found["edit"].append(edit_once(doc))
            rows.append(seconds)
            FreeCAD.closeDocument(doc.Name)
    if gui and os.environ.get("IMG2CAD_BENCH_PROFILE"):
        found["profile"] = profile_chair()
    with open(os.environ["IMG2CAD_BENCH_RESULT"], "w", encoding="utf-8") as f:
        json.dump(found, f)


def worker_main():
    code = 1
    try:
        worker()
        code = 0
    except Exception:
        import traceback
        traceback.print_exc()
    sys.stderr.flush()
    os._exit(code)


# ----------------------------------------------------------------------------- driver (plain python3)


def user_home(scratch, repo):
    if os.environ.get("FREECAD_USER_HOME"):
        return os.environ["FREECAD_USER_HOME"]
    home = os.path.join(scratch, "home")
    os.makedirs(os.path.join(home, "Mod"))
    os.symlink(repo, os.path.join(home, "Mod", "Img2CAD"))
    return home


def run_worker(command, env, result, limit=900):
    subprocess.run(command, env=dict(env, IMG2CAD_BENCH_RESULT=result), stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL, timeout=limit, check=False)
    with open(result, encoding="utf-8") as f:
        return json.load(f)


def median(rows, key):
    return statistics.median(r[key] for r in rows)


def report(headless, gui):
    print("%-15s %10s %10s %10s %7s" % ("example", "headless", "GUI", "GUI shown", "ratio"))
    for name in EXAMPLES:
        h, g = median(headless["examples"][name], "import"), median(gui["examples"][name], "import")
        shown = median(gui["examples"][name], "shown")
        print("%-15s %9.3fs %9.3fs %9.3fs %6.2fx" % (name, h, g, shown, g / h))
    h, g = statistics.median(headless["edit"]), statistics.median(gui["edit"])
    print("%-15s %9.3fs %9.3fs %10s %6.2fx" % ("edit seat_height", h, g, "", g / h))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args()
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    with tempfile.TemporaryDirectory(prefix="img2cad-bench-") as scratch:
        env = dict(os.environ, FREECAD_USER_HOME=user_home(scratch, repo), IMG2CAD_REPO=repo,
                   IMG2CAD_BENCH_RUNS=str(args.runs), QTWEBENGINE_DISABLE_SANDBOX="1")
        if args.profile:
            env["IMG2CAD_BENCH_PROFILE"] = "1"
        script = os.path.abspath(__file__)
        headless = run_worker(["freecadcmd", script], env, os.path.join(scratch, "headless.json"))
        gui = run_worker(["xvfb-run", "-a", "-s", "-screen 0 1600x1000x24", "freecad", script], env,
                         os.path.join(scratch, "gui.json"))
    print("medians of %d runs; ratio = GUI import / headless import" % args.runs)
    report(headless, gui)
    if args.profile:
        print(gui["profile"])


if os.environ.get("IMG2CAD_BENCH_RESULT"):
    worker_main()
elif __name__ == "__main__":
    main()
