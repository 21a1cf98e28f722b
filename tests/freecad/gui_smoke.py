"""GUI smoke test, run as a macro by `freecad` under Xvfb (see gui_smoke.sh), which names
examples/chair.img2cad.json on the command line before this script.

Checks that FreeCAD opened that program with the Img2CAD importer (not FEM's JSON one), and
so does FreeCADGui.loadFile; activates the Img2CAD workbench, runs the real Import command
(only the file dialog is replaced) on the chair, checks it is one undo step, renders the model
and checks the picture is not blank, undoes and redoes, runs both Export commands (with two
models in the document: the selected one, else the one picked in the question box), then
imports a malformed program and one no builder can make, checking each error message and that
nothing changed. A bad cell edit must name the part and cell in the status bar. The Image to
CAD panel, against a stand-in server that never answers a prediction: it fits the combo view,
says why no server answers, shows Cancel as cancelled (no error), can be closed mid-request
without errors, and shows progress while OK builds. Writes IMG2CAD_SMOKE_OUT/result.json and
leaves with os._exit: 0 when every check passed, else 1.
"""

import json
import os
import socket
import sys
import threading
import time
import traceback

import FreeCAD
import FreeCADGui
from PySide import QtCore, QtGui

OUT = os.environ["IMG2CAD_SMOKE_OUT"]
sys.path.insert(0, os.path.join(os.environ["IMG2CAD_REPO"], "tests", "freecad"))
from test_img2cad_commands import CHAIR, EXAMPLES, cut_away, program, write_json  # noqa: E402
from gui_checks import GuiCheckFailed, check  # noqa: E402

COMMANDS = ("Img2CAD_ImageToCAD", "Img2CAD_ImportProgram", "Img2CAD_ExportProgram", "Img2CAD_ExportStep",
            "Img2CAD_StartServer", "Img2CAD_StopServer")
MIN_INK = 0.02  # fraction of the screenshot that must differ from the white background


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


def answer_next_dialog(seen, choose=None):
    """Record the text of the next modal box or question and close it (picking `choose` in a list)."""
    def look():
        box = QtGui.QApplication.activeModalWidget()
        if isinstance(box, QtGui.QInputDialog):
            seen.append(box.labelText())
            if choose is not None:
                box.setTextValue(choose)
            box.accept()
        elif isinstance(box, QtGui.QMessageBox):
            seen.append(box.text())
            box.accept()
        elif len(seen) < 50:
            seen.append(None)
            QtCore.QTimer.singleShot(100, look)
    QtCore.QTimer.singleShot(100, look)


def import_expecting_error(chosen, path):
    """Run the Import command on `path`; returns the text of the error box it had to open."""
    seen = []
    QtCore.QTimer.singleShot(100, lambda: dismiss_message_box(seen))
    chosen.append(path)
    FreeCADGui.runCommand("Img2CAD_ImportProgram")
    return next((m for m in seen if m), "")


def smoke():
    from freecad_img2cad import builder, commands

    opened_from_the_command_line()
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

    message = import_expecting_error(chosen, write_json(OUT, "cut_away.img2cad.json", cut_away()))
    check("seat_0" in message and "extrusions[1]" in message and "cut" in message,
          "a program no builder can make: the error box names part and cut: %r" % message)
    check(object_names(doc) == built and len(doc.UndoNames) == 1, "the failed build changed nothing")

    model = builder.find_model(doc)
    model.sheets["leg_0"].set("leg_0_e0_d1", "0")
    doc.recompute()
    status = FreeCADGui.getMainWindow().statusBar().currentMessage()
    check("leg_0_e0_pad failed" in status and "Params_leg_0.leg_0_e0_d1 = 0 (was 430)" in status,
          "a bad cell edit is reported with its part and cell in the status bar: %r" % status)
    model.sheets["leg_0"].set("leg_0_e0_d1", "430")
    doc.recompute()
    check(not [o.Name for o in doc.Objects if "Invalid" in o.State], "setting the cell back heals the model")

    export_with_two_models(doc, chosen)
    return {"objects": len(built), "build_seconds": round(build_s, 3), "ink": round(ink, 4)}


def opened_from_the_command_line():
    """gui_smoke.sh starts `freecad chair.img2cad.json gui_smoke.py`; FreeCADGui.loadFile goes the same way."""
    from freecad_img2cad import provenance

    docs = [FreeCAD.getDocument(n) for n in FreeCAD.listDocuments()]
    chair = [d for d in docs if d.Label == "chair"]
    check(len(chair) == 1 and provenance.records(chair[0]), "the program named on the command line opened as a model")
    FreeCAD.closeDocument(chair[0].Name)
    before = set(FreeCAD.listDocuments())
    FreeCADGui.loadFile(CHAIR)
    (name,) = set(FreeCAD.listDocuments()) - before
    check(provenance.records(FreeCAD.getDocument(name)),
          "FreeCADGui.loadFile opens a program with the Img2CAD importer")
    FreeCAD.closeDocument(name)


def export_with_two_models(doc, chosen):
    """Export CAD program writes the selected model; with none selected it asks which."""
    from freecad_img2cad import provenance

    chosen.append(EXAMPLES[0])  # the cabinet, beside the chair
    FreeCADGui.runCommand("Img2CAD_ImportProgram")
    cabinet = [r for r in provenance.records(doc) if r.Root.startswith("Img2CAD_storagefurniture")][0]
    FreeCADGui.Selection.clearSelection()
    FreeCADGui.Selection.addSelection(doc.getObject(cabinet.Root))
    chosen.append(os.path.join(OUT, "selected"))
    FreeCADGui.runCommand("Img2CAD_ExportProgram")
    check(program.load(os.path.join(OUT, "selected" + program.SUFFIX)).category == "storagefurniture",
          "with two models, Export CAD program writes the selected one")
    FreeCADGui.Selection.clearSelection()
    seen = []
    answer_next_dialog(seen, choose=doc.getObject(cabinet.Root).Label)
    chosen.append(os.path.join(OUT, "asked"))
    FreeCADGui.runCommand("Img2CAD_ExportStep")
    question = next((m for m in seen if m), "")
    check("several Img2CAD models" in question and os.path.exists(os.path.join(OUT, "asked.step")),
          "with two models and none selected, Export STEP asks which: %r" % question)


class StandInServer:
    """Answers health; takes a prediction, reports some progress and then never answers it."""

    def __init__(self, folder):
        self.listener = socket.socket()
        self.listener.bind(("127.0.0.1", 0))
        self.listener.listen(4)
        self.address = "127.0.0.1:%d" % self.listener.getsockname()[1]
        self.token_file = os.path.join(folder, "stand-in.token")
        with open(self.token_file, "w", encoding="utf-8") as f:
            f.write("stand-in-token\n")
        threading.Thread(target=self.serve, daemon=True).start()

    def serve(self):
        while True:
            try:
                connection, _ = self.listener.accept()
            except OSError:
                return
            threading.Thread(target=self.answer, args=(connection,), daemon=True).start()

    def answer(self, connection):
        with connection, connection.makefile("rwb") as stream:
            for line in stream:
                request = json.loads(line)
                if request["method"] == "health":
                    reply = {"jsonrpc": "2.0", "id": request["id"], "result": {"status": "ok", "models": {}}}
                else:
                    reply = {"jsonrpc": "2.0", "method": "progress",
                             "params": {"id": request["id"], "fraction": 0.2, "stage": "stage1", "message": "thinking"}}
                stream.write(json.dumps(reply).encode("utf-8") + b"\n")
                stream.flush()

    def close(self):
        self.listener.close()


class Recorder:
    """Collects what goes to sys.stderr, sys.excepthook and FreeCAD.Console.PrintError meanwhile."""

    def __enter__(self):
        self.text = []
        self.saved = sys.stderr, sys.excepthook, FreeCAD.Console
        recorder = self

        class Console:
            def __getattr__(self, name):
                return getattr(recorder.saved[2], name)

            def PrintError(self, text):
                recorder.text.append(text)

        sys.stderr = self
        sys.excepthook = lambda kind, value, tb: self.text.append("%s: %s" % (kind.__name__, value))
        FreeCAD.Console = Console()
        return self

    def write(self, text):
        self.text.append(text)

    def flush(self):
        pass

    def __exit__(self, *exc):
        sys.stderr, sys.excepthook, FreeCAD.Console = self.saved

    def all(self):
        return "".join(self.text)


def settle(seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        QtGui.QApplication.processEvents()
        time.sleep(0.01)


def wait_for(condition, limit=30):
    end = time.monotonic() + limit
    while not condition():
        if time.monotonic() > end:
            raise GuiCheckFailed("still waiting after %g s" % limit)
        QtGui.QApplication.processEvents()
        time.sleep(0.01)


def panel():
    """The Image to CAD panel without a real inference server."""
    from freecad_img2cad import preferences, taskpanel

    params = FreeCAD.ParamGet(preferences.PATH)
    FreeCADGui.runCommand("Img2CAD_ImageToCAD")
    first = taskpanel.current
    settle(0.3)
    view = first.form.parentWidget()
    while not isinstance(view, QtGui.QScrollArea):
        view = view.parentWidget()
    clipped = [b.text() for b in first.form.findChildren(QtGui.QPushButton)
               if b.mapTo(view.viewport(), b.rect().topRight()).x() > view.viewport().width()]
    check(not clipped, "at the default width every button of the panel is in view (clipped: %s)" % clipped)
    status = first.status.text()
    check("No Img2CAD server is running (none is recorded in %s)" % os.environ["IMG2CAD_RUNTIME_DIR"] in status
          and "Predict starts one with" in status and "no Python interpreter" not in status,
          "with no server, the panel says why and what Predict will do: %r" % status)
    first.reject()

    server = StandInServer(OUT)
    params.SetString("ServerAddress", server.address)
    params.SetString("TokenFile", server.token_file)
    try:
        FreeCADGui.runCommand("Img2CAD_ImageToCAD")
        second = taskpanel.current
        check("running" in second.status.text(), "the panel sees the stand-in server: %r" % second.status.text())
        second.set_image(os.path.join(os.environ["IMG2CAD_REPO"], "examples", "images", "chair.jpg"))
        with Recorder() as seen:
            second.start()
            wait_for(lambda: second.progress.value() > 0)
            second.cancel()
            settle(0.5)
        check(second.progress_text.text() == "Cancelled." and second.predict_button.isEnabled() and not seen.all(),
              "Cancel says cancelled, with no error: %r / %r" % (second.progress_text.text(), seen.all()))
        with Recorder() as seen:
            second.start()
            wait_for(lambda: second.progress.value() > 0)
            second.reject()  # closing the panel mid-request
            settle(1.0)
        check(not FreeCADGui.Control.activeDialog() and not seen.all(),
              "closing the panel during Predict leaves no error: %r" % seen.all())
    finally:
        params.SetString("ServerAddress", "")
        params.SetString("TokenFile", "")
        server.close()
    build_through_the_panel()


def build_through_the_panel():
    """OK builds the chosen candidate with progress in the panel, as one undo step."""
    from freecad_img2cad import commands, taskpanel

    doc = FreeCAD.newDocument("panel_build")
    FreeCADGui.runCommand("Img2CAD_ImageToCAD")
    third = taskpanel.current
    data = program.to_dict(program.load(CHAIR))
    third.reply = {"candidates": [{"program": data, "parts": len(data["parts"]), "score": 1.0, "source": "test"}],
                   "seconds": {"total": 0.0}}
    third.candidate_list.addItem(taskpanel.candidate_text(1, third.reply["candidates"][0]))
    third.candidate_list.setCurrentRow(0)
    values, ticks = [], []
    third.progress.valueChanged.connect(values.append)
    timer = QtCore.QTimer()
    timer.timeout.connect(lambda: ticks.append(time.monotonic()))
    timer.start(20)
    check(third.accept(), "OK built the candidate")
    timer.stop()
    check(len(set(values)) >= len(data["parts"]) and ticks,
          "the build showed its progress (%d steps) and the GUI kept handling events (%d ticks)"
          % (len(set(values)), len(ticks)))
    check(doc.UndoNames == [commands.IMPORT_TRANSACTION], "as one undo step")


def main():
    result = {"ok": False}
    try:
        found = smoke()
        panel()
        result.update(found, ok=True)
    except Exception as e:
        traceback.print_exc()
        result["error"] = "%s: %s" % (type(e).__name__, e)
    with open(os.path.join(OUT, "result.json"), "w", encoding="utf-8") as f:
        json.dump(result, f)
    print("smoke result:", json.dumps(result), flush=True)
    os._exit(0 if result["ok"] else 1)


main()
