"""GUI smoke test, run as a macro by `freecad` under Xvfb (see gui_smoke.sh).

Activates the Img2CAD workbench, runs the real Import command (only the file dialog is
replaced) on examples/chair.img2cad.json, checks it is one undo step, renders the model and
checks the picture is not blank, undoes and redoes, runs both Export commands, then imports a
malformed program and one PartDesign cannot build, checking each error message and that
nothing changed. Writes IMG2CAD_SMOKE_OUT/result.json and leaves with os._exit: 0 when every
check passed, else 1.
"""

import json
import os
import sys
import time
import traceback

import FreeCAD
import FreeCADGui
from PySide import QtCore, QtGui

OUT = os.environ["IMG2CAD_SMOKE_OUT"]
sys.path.insert(0, os.path.join(os.environ["IMG2CAD_REPO"], "tests", "freecad"))
from test_img2cad_commands import CHAIR, program, split_by_cut, write_json  # noqa: E402

COMMANDS = ("Img2CAD_ImageToCAD", "Img2CAD_ImportProgram", "Img2CAD_ExportProgram", "Img2CAD_ExportStep",
            "Img2CAD_StartServer", "Img2CAD_StopServer")
MIN_INK = 0.02  # fraction of the screenshot that must differ from the white background


class SmokeFailure(AssertionError):
    pass


def check(condition, message):
    if not condition:
        raise SmokeFailure(message)
    print("ok:", message)


def object_names(doc):
    return sorted(o.Name for o in doc.Objects)


def ink_fraction(png):
    """Share of pixels that are not (near) white: a blank render gives 0."""
    image = QtGui.QImage(png)
    check(not image.isNull(), "screenshot %s is readable" % png)
    small = image.scaled(200, 150)  # sampling keeps the count fast
    inked = 0
    for y in range(small.height()):
        for x in range(small.width()):
            c = QtGui.QColor(small.pixel(x, y))
            inked += min(c.red(), c.green(), c.blue()) < 235
    return inked / float(small.width() * small.height())


def dismiss_message_box(seen):
    """Record and close the modal error box the failed import opens (it blocks until closed)."""
    box = QtGui.QApplication.activeModalWidget()
    if isinstance(box, QtGui.QMessageBox):
        seen.append(box.text())
        box.accept()
    elif len(seen) < 50:  # not open yet: look again shortly
        seen.append(None)
        QtCore.QTimer.singleShot(100, lambda: dismiss_message_box(seen))


def import_expecting_error(chosen, path):
    """Run the Import command on `path`; returns the text of the error box it had to open."""
    seen = []
    QtCore.QTimer.singleShot(100, lambda: dismiss_message_box(seen))
    chosen.append(path)
    FreeCADGui.runCommand("Img2CAD_ImportProgram")
    return next((m for m in seen if m), "")


def smoke():
    from freecad_img2cad import commands

    FreeCADGui.activateWorkbench("Img2CADWorkbench")
    check(FreeCADGui.activeWorkbench().name() == "Img2CADWorkbench", "Img2CAD workbench is active")
    registered = set(FreeCADGui.listCommands())
    check(all(c in registered for c in COMMANDS), "commands registered: %s" % ", ".join(COMMANDS))
    toolbar = FreeCADGui.getMainWindow().findChild(QtGui.QToolBar, "Img2CAD")
    check(toolbar is not None and len(toolbar.actions()) == len(commands.TOOLBAR), "Img2CAD toolbar has the commands")

    doc = FreeCAD.newDocument("smoke")
    chosen = []
    commands.choose_file = lambda *a, **k: chosen.pop(0)  # stands in for the file dialog
    chosen.append(CHAIR)
    started = time.monotonic()
    FreeCADGui.runCommand("Img2CAD_ImportProgram")
    build_s = time.monotonic() - started
    built = object_names(doc)
    check(len(built) > 10, "the import built %d objects in %.2f s" % (len(built), build_s))
    check(doc.UndoNames == [commands.IMPORT_TRANSACTION], "one undo step named %r" % commands.IMPORT_TRANSACTION)
    check(not [o.Name for o in doc.Objects if "Invalid" in o.State], "no invalid feature")

    view = FreeCADGui.getDocument(doc.Name).activeView()
    view.viewIsometric()
    view.fitAll()
    png = os.path.join(OUT, "chair.png")
    view.saveImage(png, 800, 600, "White")
    ink = ink_fraction(png)
    check(ink > MIN_INK, "screenshot shows the model (%.1f%% of pixels inked)" % (100 * ink))

    doc.undo()
    check(object_names(doc) == [], "undo removes the whole model")
    doc.redo()
    check(object_names(doc) == built, "redo brings it back")

    chosen.append(os.path.join(OUT, "exported"))  # the commands add the missing suffix
    FreeCADGui.runCommand("Img2CAD_ExportProgram")
    exported = program.load(os.path.join(OUT, "exported" + program.SUFFIX))
    check(len(exported.parts) == len(program.load(CHAIR).parts), "Export CAD program wrote the program")
    chosen.append(os.path.join(OUT, "exported"))
    FreeCADGui.runCommand("Img2CAD_ExportStep")
    with open(os.path.join(OUT, "exported.step"), "rb") as f:
        check(f.read(12) == b"ISO-10303-21", "Export STEP wrote a STEP file")

    data = program.to_dict(program.load(CHAIR))
    data["parts"][0]["extrusions"][0]["extent"]["distance"] = 0
    bad = write_json(OUT, "bad.img2cad.json", data)
    message = import_expecting_error(chosen, bad)
    check("bad.img2cad.json" in message and "parts[0].extrusions[0].extent.distance" in message,
          "a malformed program: the error box names the file and the field: %r" % message)
    check(object_names(doc) == built and len(doc.UndoNames) == 1, "the malformed program changed nothing")

    message = import_expecting_error(chosen, write_json(OUT, "split.img2cad.json", split_by_cut()))
    check("seat_0" in message and "Pocket" in message,
          "a program PartDesign cannot build: the error box names part and feature: %r" % message)
    check(object_names(doc) == built and len(doc.UndoNames) == 1, "the failed build changed nothing")
    return {"objects": len(built), "build_seconds": round(build_s, 3), "ink": round(ink, 4)}


def main():
    result = {"ok": False}
    try:
        result.update(smoke(), ok=True)
    except Exception as e:
        traceback.print_exc()
        result["error"] = "%s: %s" % (type(e).__name__, e)
    with open(os.path.join(OUT, "result.json"), "w", encoding="utf-8") as f:
        json.dump(result, f)
    print("smoke result:", json.dumps(result), flush=True)
    os._exit(0 if result["ok"] else 1)


main()
