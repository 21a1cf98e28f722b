"""GUI test of the Image to CAD task panel, run as a macro by `freecad` under Xvfb (see
gui_smoke.sh). Starts the real inference server with the Start command (the venv's Python,
shipped models), opens the panel with the real command, predicts candidates for
examples/images/chair.jpg while checking the GUI keeps handling events, checks thumbnails
and the overlay, builds the first candidate (one undo step), screenshots the window, then
cancels a second request mid-way and stops the server. Writes IMG2CAD_SMOKE_OUT/result.json
and leaves with os._exit: 0 when every check passed, else 1.
"""

import json
import os
import sys
import time
import traceback

import FreeCAD
import FreeCADGui
from PySide import QtGui

OUT = os.environ["IMG2CAD_SMOKE_OUT"]
REPO = os.environ["IMG2CAD_REPO"]
sys.path.insert(0, os.path.join(REPO, "tests", "freecad"))
from gui_checks import GuiCheckFailed, check  # noqa: E402
PHOTO = os.path.join(REPO, "examples", "images", "chair.jpg")
REQUEST_LIMIT_S = 240
# Longest the GUI thread may go without handling events during a request: 1 s, or a quarter of the
# request on a loaded machine (where scheduling alone stretches the gaps). A request run on the GUI
# thread would freeze it for the whole request, so either bound still catches that.
MAX_GUI_GAP_S = 1.0
MAX_GUI_GAP_SHARE = 0.25
MIN_INK = 0.02


def wait_while(condition, limit):
    """Handle GUI events until `condition()` is false; returns the longest gap between two rounds."""
    started = last = time.monotonic()
    gap = 0.0
    while condition():
        QtGui.QApplication.processEvents()
        now = time.monotonic()
        gap, last = max(gap, now - last), now
        if now - started > limit:
            raise GuiCheckFailed("still waiting after %g s" % limit)
        time.sleep(0.01)
    return gap


def ink_fraction(image):
    small = image.scaled(200, 150)
    inked = sum(min(QtGui.QColor(small.pixel(x, y)).getRgb()[:3]) < 235
                for y in range(small.height()) for x in range(small.width()))
    return inked / float(small.width() * small.height())


def run():
    from freecad_img2cad import builder, client, commands, preferences, taskpanel

    FreeCAD.ParamGet(preferences.PATH).SetString("PythonExecutable", os.path.join(REPO, ".venv", "bin", "python"))
    FreeCADGui.activateWorkbench("Img2CADWorkbench")
    FreeCADGui.runCommand("Img2CAD_StartServer")
    connection, started = preferences.connect(start=False)
    with connection:
        check(connection.call("health")["status"] == "ok", "the Start command started a server at %s" % connection.address)

    doc = FreeCAD.newDocument("panel")
    FreeCADGui.runCommand("Img2CAD_ImageToCAD")
    panel = taskpanel.current
    check(panel is not None and FreeCADGui.Control.activeDialog(), "the Image to CAD command opened the panel")
    check("running" in panel.status.text(), "the panel shows the server status: %r" % panel.status.text())
    panel.set_image(PHOTO)
    check(panel.preview.pixmap() is not None and not panel.preview.pixmap().isNull(), "the photo is previewed")
    panel.category.setCurrentText("chair")
    panel.candidates.setValue(2)
    check(panel.params()["temperature"] == taskpanel.DEFAULT_VARIETY, "the request carries the Variety setting")
    started = time.monotonic()
    panel.start()
    check(panel.busy() and not panel.predict_button.isEnabled(), "the request runs in a worker thread")
    gap = wait_while(panel.busy, REQUEST_LIMIT_S)
    seconds = time.monotonic() - started
    check(gap < max(MAX_GUI_GAP_S, MAX_GUI_GAP_SHARE * seconds),
          "the GUI kept handling events (longest gap %.3f s of a %.1f s request)" % (gap, seconds))
    QtGui.QApplication.processEvents()
    check(panel.reply is not None, "candidates arrived in %.1f s: %s" % (seconds, panel.progress_text.text()))
    count = panel.candidate_list.count()
    check(count == len(panel.reply["candidates"]) >= 1, "%d candidate thumbnail(s) listed" % count)
    check(not panel.candidate_list.item(0).icon().isNull(), "the first candidate has a thumbnail")
    first = panel.candidate_list.item(0).text()
    check(panel.params()["fit"] == "fast" and "fit " in first and "%" in first,
          "each candidate shows how well it fits the photo: %r" % first)
    check(panel.overlay.pixmap() is not None and not panel.overlay.pixmap().isNull(),
          "the model is drawn over the photo")
    panel.overlay.pixmap().save(os.path.join(OUT, "overlay.png"))
    window = FreeCADGui.getMainWindow()
    QtGui.QApplication.primaryScreen().grabWindow(window.winId()).save(os.path.join(OUT, "panel_window.png"))
    panel_shot = panel.form.grab().toImage()
    panel_shot.save(os.path.join(OUT, "panel.png"))
    check(ink_fraction(panel_shot) > MIN_INK, "the panel screenshot shows photo, thumbnails and overlay")

    parts = panel.selected()["parts"]
    panel.accept()
    QtGui.QApplication.processEvents()
    check(not FreeCADGui.Control.activeDialog(), "OK closed the panel")
    model = builder.find_model(doc)
    check(len(model.part_containers) == parts and all(model.part_bodies.values()),
          "the chosen candidate was built: %d parts, %d bodies" % (parts, len(model.bodies)))
    check(doc.UndoNames == [commands.IMPORT_TRANSACTION], "as one undo step")
    check(not [o.Name for o in doc.Objects if "Invalid" in o.State], "no invalid feature")

    view = FreeCADGui.getDocument(doc.Name).activeView()
    view_png = os.path.join(OUT, "panel_model.png")
    view.saveImage(view_png, 800, 600, "White")
    ink = ink_fraction(QtGui.QImage(view_png))
    check(ink > MIN_INK, "the 3D view shows the model (%.1f%% of pixels inked)" % (100 * ink))

    FreeCADGui.runCommand("Img2CAD_ImageToCAD")
    second = taskpanel.current
    second.set_image(PHOTO)
    second.candidates.setValue(8)
    second.start()
    wait_while(lambda: second.progress.value() == 0 and second.busy(), 60)
    second.cancel()
    check(not second.busy() and second.predict_button.isEnabled(), "Cancel stopped the request at once")
    second.reject()
    connection, _ = preferences.connect(start=False)
    with connection:
        health = connection.call("health")
    check(health["status"] == "ok", "the server survived the cancelled request")

    FreeCADGui.runCommand("Img2CAD_StopServer")
    time.sleep(1.0)
    try:
        preferences.connect(start=False, timeout=2)[0].call("health", timeout=2)
        stopped = False
    except (client.ConnectionFailed, client.ServerError):
        stopped = True
    check(stopped, "the Stop command stopped the server")
    return {"request_seconds": round(seconds, 2), "gui_gap_seconds": round(gap, 3), "ink": round(ink, 4),
            "candidates": count}


def stop_server():
    """Whatever happened, leave no server behind."""
    from freecad_img2cad import client, preferences

    try:
        connection, _ = preferences.connect(start=False, timeout=2)
        with connection:
            connection.call("shutdown", timeout=5)
    except (client.ConnectionFailed, client.ServerError):
        pass


def main():
    result = {"ok": False}
    try:
        result.update(run(), ok=True)
    except Exception as e:
        traceback.print_exc()
        result["error"] = "%s: %s" % (type(e).__name__, e)
    finally:
        stop_server()
    with open(os.path.join(OUT, "result.json"), "w", encoding="utf-8") as f:
        json.dump(result, f)
    print("panel result:", json.dumps(result), flush=True)
    os._exit(0 if result["ok"] else 1)


main()
