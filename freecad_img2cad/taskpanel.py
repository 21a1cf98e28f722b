"""The *Image to CAD…* task panel: choose a photo, ask the inference server for candidates
(in a worker thread, with progress and Cancel, so the GUI never freezes), look at each
candidate's thumbnail and at the model drawn over the photo, and build the chosen one as an
editable PartDesign model in one undo step, its progress shown in the panel.

The panel fits the combo view at its default width, and it can be closed at any time: a
request still running is cancelled and its last signals are dropped, since the panel's
widgets are gone by then.
"""

import base64
import os

import FreeCAD
import FreeCADGui
from PySide import QtCore, QtGui

from . import client, commands, preferences, program

CATEGORIES = ("auto",) + program.CATEGORIES
IMAGE_FILTER = "Images (*.jpg *.jpeg *.png *.webp *.bmp *.tif *.tiff)"
PREVIEW_SIDE = 200  # px: the panel sits in the narrow combo view
THUMBNAIL_SIZE = QtCore.QSize(96, 72)
FIT_MODES = ("off", "fast", "full")  # the server's `fit` parameter
DEFAULT_VARIETY = 0.25  # the server's default sampling temperature (img2cad.stage2.TEMPERATURE)
STATUS_TIMEOUT = 1.0  # s: the status check runs on the GUI thread, so it must be quick
CANCEL_WAIT_MS = 5000  # how long Cancel waits for the worker to notice the broken connection


class PredictWorker(QtCore.QObject):
    """Runs one blocking `predict` call on its QThread; reports through queued signals."""

    progress = QtCore.Signal(float, str)
    finished = QtCore.Signal(object)
    failed = QtCore.Signal(str)

    def __init__(self, params):
        QtCore.QObject.__init__(self)
        self.params = params
        self.connection = None
        self.cancelled = False

    def run(self):
        try:
            self.connection, _ = preferences.connect(start=True)
            if self.cancelled:
                raise client.ConnectionFailed("request cancelled")
            self.finished.emit(self.connection.call("predict", self.params, progress=self._progress))
        except (client.ConnectionFailed, client.ServerError, ValueError) as e:
            self.failed.emit(str(e))
        except Exception as e:  # a bug: still end the request in the panel, not in a dead thread
            self.failed.emit("internal error: %s: %s" % (type(e).__name__, e))
        finally:
            if self.connection is not None:
                self.connection.close()

    def _progress(self, params):
        text = "%s %s" % (params.get("stage", ""), params.get("message", ""))
        self.progress.emit(float(params.get("fraction", 0.0)), text.strip())

    def cancel(self):
        """From the GUI thread: break the connection; the server cancels the request."""
        self.cancelled = True
        if self.connection is not None:
            self.connection.abort()


class ImageToCADPanel:
    def __init__(self, image=""):
        self.reply = None
        self.thread = self.worker = None
        self.closed = False
        self.form = QtGui.QWidget()
        self.form.setWindowTitle("Image to CAD")
        layout = QtGui.QVBoxLayout(self.form)
        layout.addWidget(self._image_group())
        layout.addWidget(self._options_group())
        layout.addWidget(self._run_group())
        layout.addWidget(self._result_group())
        self.set_image(image)
        self.refresh_status()
        self.form.destroyed.connect(self._gone)  # FreeCAD may close the dialog without asking reject()

    # ---------------------------------------------------------------- widgets

    def _image_group(self):
        group = QtGui.QGroupBox("Photo")
        grid = QtGui.QGridLayout(group)
        self.image_edit = QtGui.QLineEdit()
        self.image_edit.editingFinished.connect(lambda: self.set_image(self.image_edit.text()))
        browse = QtGui.QPushButton("Browse…")
        browse.clicked.connect(self.choose_image)
        self.preview = QtGui.QLabel("no photo chosen")
        self.preview.setAlignment(QtCore.Qt.AlignCenter)
        self.preview.setMinimumHeight(PREVIEW_SIDE // 2)
        grid.addWidget(self.image_edit, 0, 0)
        grid.addWidget(browse, 0, 1)
        grid.addWidget(self.preview, 1, 0, 1, 2)
        return group

    def _options_group(self):
        group = QtGui.QGroupBox("Options")
        form = QtGui.QFormLayout(group)
        form.setRowWrapPolicy(QtGui.QFormLayout.WrapLongRows)  # fields go below their labels when narrow
        self.category = QtGui.QComboBox()
        self.category.addItems(list(CATEGORIES))
        self.candidates = QtGui.QSpinBox()
        self.candidates.setRange(1, 8)
        self.candidates.setValue(3)
        self.guidance = QtGui.QCheckBox("symmetry guidance")
        self.guidance.setChecked(True)
        self.variety = QtGui.QDoubleSpinBox()
        self.variety.setRange(0.0, 2.0)
        self.variety.setSingleStep(0.05)
        self.variety.setValue(DEFAULT_VARIETY)
        self.variety.setToolTip("Sampling temperature: 0 gives the most typical model (the same on every run), "
                                "1 the model's full spread; higher values make candidates differ more.")
        self.fit = QtGui.QComboBox()
        self.fit.addItems(list(FIT_MODES))
        self.fit.setCurrentText("fast")
        self.fit.setToolTip("Fit each candidate's camera and dimensions to the photo's outline and rank by how well "
                            "it matches: off keeps the models' first answers unchecked, full fits longer.")
        self.known = QtGui.QLineEdit()
        self.known.setPlaceholderText("e.g. seat height 450 mm")
        self.known.setToolTip("Optional: one real size of the object, to scale the model to it.")
        form.addRow("Category", self.category)
        form.addRow("Candidates", self.candidates)
        form.addRow("", self.guidance)
        form.addRow("Variety", self.variety)
        form.addRow("Fit to photo", self.fit)
        form.addRow("Known dimension", self.known)
        return group

    def _run_group(self):
        group = QtGui.QGroupBox("Server")
        grid = QtGui.QGridLayout(group)
        self.status = QtGui.QLabel()
        self.status.setWordWrap(True)
        self.predict_button = QtGui.QPushButton("Predict")
        self.predict_button.clicked.connect(self.start)
        self.cancel_button = QtGui.QPushButton("Cancel")
        self.cancel_button.setEnabled(False)
        self.cancel_button.clicked.connect(self.cancel)
        self.progress = QtGui.QProgressBar()
        self.progress.setRange(0, 100)
        self.progress_text = QtGui.QLabel()
        grid.addWidget(self.status, 0, 0, 1, 2)
        grid.addWidget(self.predict_button, 1, 0)
        grid.addWidget(self.cancel_button, 1, 1)
        grid.addWidget(self.progress, 2, 0, 1, 2)
        grid.addWidget(self.progress_text, 3, 0, 1, 2)
        return group

    def _result_group(self):
        group = QtGui.QGroupBox("Candidates")
        box = QtGui.QVBoxLayout(group)
        hint = QtGui.QLabel("OK builds the selected one.")
        hint.setWordWrap(True)
        box.addWidget(hint)
        self.candidate_list = QtGui.QListWidget()
        self.candidate_list.setViewMode(QtGui.QListView.IconMode)
        self.candidate_list.setIconSize(THUMBNAIL_SIZE)
        self.candidate_list.setFlow(QtGui.QListView.LeftToRight)
        self.candidate_list.setFixedHeight(THUMBNAIL_SIZE.height() + 40)
        self.candidate_list.currentRowChanged.connect(self.show_overlay)
        self.overlay = QtGui.QLabel("the photo and the chosen model drawn over it appear here")
        self.overlay.setAlignment(QtCore.Qt.AlignCenter)
        self.overlay.setWordWrap(True)
        self.overlay.setMinimumHeight(PREVIEW_SIDE // 2)
        box.addWidget(self.candidate_list)
        box.addWidget(self.overlay)
        return group

    # ---------------------------------------------------------------- FreeCAD's task-panel interface

    def getStandardButtons(self):
        return int(QtGui.QDialogButtonBox.Ok | QtGui.QDialogButtonBox.Cancel)

    def accept(self):
        candidate = self.selected()
        if candidate is None:
            self.progress_text.setText("Predict first, then choose a candidate.")
            return False
        try:
            self.build(candidate)
        except commands.USER_ERRORS as e:
            commands.report_error(commands.IMPORT_TRANSACTION, e)
            return False
        self.close()
        return True

    def reject(self):
        self.close()
        return True

    def close(self):
        """Cancel what runs and close; later signals of the worker are dropped (the widgets go
        with the dialog)."""
        self.cancel()
        self.closed = True
        FreeCADGui.Control.closeDialog()

    def _gone(self, *args):
        self.closed = True
        if self.worker is not None:
            self.worker.cancel()

    # ---------------------------------------------------------------- actions

    def choose_image(self):
        path = commands.choose_file("Choose a photo", IMAGE_FILTER)
        if path:
            self.set_image(path)

    def set_image(self, path):
        self.image_edit.setText(path)
        pixmap = QtGui.QPixmap(path) if path else QtGui.QPixmap()
        if pixmap.isNull():
            self.preview.setText("cannot show %s" % path if path else "no photo chosen")
            self.preview.setPixmap(QtGui.QPixmap())
        else:
            self.preview.setPixmap(pixmap.scaled(PREVIEW_SIDE, PREVIEW_SIDE, QtCore.Qt.KeepAspectRatio,
                                                 QtCore.Qt.SmoothTransformation))

    def refresh_status(self):
        health, text = preferences.server_status(STATUS_TIMEOUT)
        if health is not None:
            loaded = [stage for stage, state in health.get("models", {}).items() if state.get("loaded")]
            text += "; models loaded: %s" % (", ".join(loaded) or "not yet (they load on the first request)")
        self.status.setText(text)

    def params(self):
        params = {"image": os.path.abspath(self.image_edit.text()), "name": os.path.basename(self.image_edit.text()),
                  "category": self.category.currentText(), "candidates": self.candidates.value(),
                  "guidance": self.guidance.isChecked(), "temperature": round(self.variety.value(), 2),
                  "fit": self.fit.currentText(),
                  "formats": ["thumbnail", "overlay"]}
        if self.known.text().strip():
            params["known_dimension"] = self.known.text().strip()
        return params

    def start(self):
        if not os.path.isfile(self.image_edit.text()):
            self.progress_text.setText("Choose a photo first.")
            return
        self.cancel()
        self.reply = None
        self.candidate_list.clear()
        self.worker = PredictWorker(self.params())
        self.thread = QtCore.QThread()
        self.worker.moveToThread(self.thread)
        self.thread.started.connect(self.worker.run)
        worker = self.worker  # each slot hears which request spoke: a cancelled one's last words are dropped
        worker.progress.connect(lambda fraction, text: self.on_progress(worker, fraction, text))
        worker.finished.connect(lambda reply: self.on_finished(worker, reply))
        worker.failed.connect(lambda message: self.on_failed(worker, message))
        self.worker.finished.connect(self.thread.quit)
        self.worker.failed.connect(self.thread.quit)
        _keep_until_finished(self.thread, self.worker)
        self.predict_button.setEnabled(False)
        self.cancel_button.setEnabled(True)
        self.progress.setValue(0)
        self.progress_text.setText("connecting…")
        self.thread.start()

    def cancel(self):
        """Stop a running request; the panel says so plainly (a cancel is no failure)."""
        if self.busy():
            self.worker.cancel()
            self.thread.quit()
            self.thread.wait(CANCEL_WAIT_MS)
            self.progress.setValue(0)
            self.progress_text.setText("Cancelled.")
            FreeCAD.Console.PrintMessage("Image to CAD: request cancelled\n")
        if not self.closed:
            self._idle()

    def busy(self):
        return self.thread is not None and self.thread.isRunning()

    def _idle(self):
        self.predict_button.setEnabled(True)
        self.cancel_button.setEnabled(False)

    def _current(self, worker):
        """True when `worker` runs this open panel's request and was not cancelled."""
        return not self.closed and worker is self.worker and not worker.cancelled

    def on_progress(self, worker, fraction, text):
        if self._current(worker):
            self.progress.setValue(round(100 * fraction))
            self.progress_text.setText(text)

    def on_finished(self, worker, reply):
        if not self._current(worker):
            return
        self._idle()
        self.reply = reply
        self.progress.setValue(100)
        rejected = len(reply.get("rejected", ()))
        self.progress_text.setText("%d candidate(s) in %.1f s%s" % (
            len(reply["candidates"]), reply["seconds"]["total"], ", %d could not be built" % rejected if rejected else ""))
        for number, candidate in enumerate(reply["candidates"], 1):
            item = QtGui.QListWidgetItem(_icon(candidate.get("thumbnail")), candidate_text(number, candidate))
            item.setToolTip("score %.3g, from %s" % (candidate["score"], candidate["source"]))
            self.candidate_list.addItem(item)
        self.candidate_list.setCurrentRow(0)

    def on_failed(self, worker, message):
        if not self._current(worker):
            return
        self._idle()
        self.progress.setValue(0)
        self.progress_text.setText("Failed: %s" % message)
        FreeCAD.Console.PrintError("Image to CAD failed: %s\n" % message)

    def selected(self):
        row = self.candidate_list.currentRow()
        if self.reply is None or not 0 <= row < len(self.reply["candidates"]):
            return None
        return self.reply["candidates"][row]

    def show_overlay(self, row):
        candidate = self.selected()
        pixmap = _pixmap(candidate.get("overlay")) if candidate else QtGui.QPixmap()
        if pixmap.isNull():
            self.overlay.setText("no overlay for this candidate")
        else:
            self.overlay.setPixmap(pixmap.scaled(PREVIEW_SIDE, PREVIEW_SIDE, QtCore.Qt.KeepAspectRatio,
                                                 QtCore.Qt.SmoothTransformation))

    def build(self, candidate):
        """Build `candidate` in the active document (a new one if none) as one undo step,
        showing its progress: the panel repaints between parts, and takes no input meanwhile."""
        prog = program.from_dict(candidate["program"])
        doc = FreeCAD.ActiveDocument
        if doc is None:
            stem = program.stem(self.image_edit.text()) or "Img2CAD"
            doc = FreeCAD.newDocument(stem, stem)
        self.form.setEnabled(False)
        QtGui.QApplication.setOverrideCursor(QtCore.Qt.WaitCursor)
        try:
            model = commands.build_program(doc, prog, progress=self.on_build_progress)
        finally:
            QtGui.QApplication.restoreOverrideCursor()
            self.form.setEnabled(True)
        commands.fit_view(doc)
        return model

    def on_build_progress(self, fraction, text):
        self.progress.setValue(round(100 * fraction))
        self.progress_text.setText("Building: %s" % text)
        QtGui.QApplication.processEvents(QtCore.QEventLoop.ExcludeUserInputEvents)


def _pixmap(encoded):
    pixmap = QtGui.QPixmap()
    if encoded:
        pixmap.loadFromData(QtCore.QByteArray(base64.b64decode(encoded)), "PNG")
    return pixmap


def candidate_text(number, candidate):
    """The list entry of a candidate: its rank, parts, how well it fits the photo and where it came from."""
    fit = candidate.get("fit") or {}
    match = "fit %.0f %%" % (100 * fit["iou"]) if "iou" in fit else "not fitted"
    return "%d: %d parts, %s (%s)" % (number, candidate["parts"], match, candidate.get("source", "?"))


def _icon(encoded):
    return QtGui.QIcon(_pixmap(encoded))


current = None  # the open panel, for macros and tests
_running = []  # (thread, worker) of requests not finished yet: a closed panel's thread must outlive it


def _keep_until_finished(thread, worker):
    pair = (thread, worker)
    _running.append(pair)
    thread.finished.connect(lambda: _running.remove(pair) if pair in _running else None)


def open_panel(image=""):
    global current
    current = ImageToCADPanel(image)
    FreeCADGui.Control.showDialog(current)
    return current
