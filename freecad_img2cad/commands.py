"""The Img2CAD workbench commands and the plain functions behind them.

All the work is in `import_program`, `build_program`, `export_program` and `export_step`,
which need no GUI: the menu commands, File > Open, the headless batch converter and the
freecadcmd tests all run exactly the same code. The command classes only add file dialogs,
message boxes and view fitting.
"""

import os

import FreeCAD

from . import builder, program, provenance, readback, resources

IMPORT_TRANSACTION = "Import CAD program"
PROGRAM_FILTER = "Img2CAD program (*%s)" % program.SUFFIX
STEP_FILTER = "STEP (*.step *.stp)"
PREFERENCES = "User parameter:BaseApp/Preferences/Mod/Img2CAD"
# Failures a user can cause and fix (LookupError: no model in the document); anything else
# is a bug and keeps its traceback.
USER_ERRORS = (program.ProgramError, builder.BuildError, LookupError, OSError)


# ----------------------------------------------------------------------------- logic


def import_program(doc, path, progress=None):
    """Load the program file `path` and build it into `doc` as one undo step.

    Raises ProgramError (bad file) or BuildError (a feature failed); `doc` is then unchanged.
    """
    return build_program(doc, program.load(path), progress)


def build_program(doc, prog, progress=None):
    """Build `prog` into `doc` inside one transaction. On failure the transaction is aborted,
    which removes everything the build added when the document records undo (the GUI); when it
    does not (freecadcmd), the builder removes its objects itself. Either way the document and
    its undo stack end up unchanged."""
    doc.openTransaction(IMPORT_TRANSACTION)
    try:
        model = builder.build(doc, prog, progress)
    except BaseException:
        doc.abortTransaction()
        raise
    doc.commitTransaction()
    return model


def export_program(doc, path, name=None):
    """Read the (possibly edited) model in `doc` back into a program and save it atomically.
    `name` picks the model when the document holds several (see model_name)."""
    prog = readback.read_program(doc, name)
    program.save(prog, path)
    return prog


def export_step(doc, path, name=None):
    """Write the model in `doc` (the one `name` picks) as one STEP file, atomically; deleted
    parts are left out, with a warning."""
    model = builder.find_model(doc, name)
    for part in model.missing:
        FreeCAD.Console.PrintWarning("%s: the part %s was deleted and is left out of the STEP file\n"
                                     % (builder.root_label(model.provenance), part))
    builder.export_step(model, path)
    return model


def model_name(doc, objects=(), ask=None):
    """The root name of the model an export should write: the one the `objects` (a selection)
    belong to, else the document's only model, else the one `ask(records)` picks ('' when the
    user cancels). LookupError when there is none, when the objects belong to several, or when
    the document holds several and there is nobody to ask."""
    records = provenance.records(doc)
    if not records:
        raise LookupError("document %s holds no Img2CAD model" % doc.Label)
    chosen = {r.Root: r for r in (builder.model_containing(o) for o in objects) if r is not None}
    if len(chosen) > 1:
        raise LookupError("the selection belongs to several Img2CAD models (%s): select objects of one of them"
                          % ", ".join(sorted(builder.root_label(r) for r in chosen.values())))
    if chosen:
        return next(iter(chosen))
    if len(records) > 1 and ask is not None:
        return ask(records)
    if len(records) > 1:
        raise LookupError("document %s holds several Img2CAD models (%s): select the one to export"
                          % (doc.Label, ", ".join(sorted(builder.root_label(r) for r in records))))
    return records[0].Root


def failure_text(path, error):
    """One line naming the file first, whether or not the error already does."""
    text = str(error)
    return text if text.startswith(str(path)) else "%s: %s" % (path, text)


def with_suffix(path, suffixes):
    """`path` unchanged if it ends with one of `suffixes`, else with the first one appended
    (save dialogs do not add a double suffix such as .img2cad.json)."""
    if path.lower().endswith(tuple(s.lower() for s in suffixes)):
        return path
    return path + suffixes[0]


# ----------------------------------------------------------------------------- GUI helpers


def choose_file(title, file_filter, save=False):
    """A file dialog starting in the last folder used; returns a path or '' if cancelled."""
    from PySide import QtGui
    import FreeCADGui

    params = FreeCAD.ParamGet(PREFERENCES)
    start = params.GetString("LastFolder", os.path.expanduser("~"))
    ask = QtGui.QFileDialog.getSaveFileName if save else QtGui.QFileDialog.getOpenFileName
    path, _ = ask(FreeCADGui.getMainWindow(), title, start, file_filter)
    if path:
        params.SetString("LastFolder", os.path.dirname(path))
    return path


def report_error(title, error):
    """Tell the user why an action failed: report view and a message box."""
    from PySide import QtGui
    import FreeCADGui

    FreeCAD.Console.PrintError("%s failed: %s\n" % (title, error))
    QtGui.QMessageBox.critical(FreeCADGui.getMainWindow(), title, "%s failed:\n\n%s" % (title, error))


def fit_view(doc):
    import FreeCADGui

    gui_doc = FreeCADGui.getDocument(doc.Name)
    view = gui_doc.activeView() if gui_doc else None
    if view is not None and hasattr(view, "fitAll"):
        view.viewIsometric()
        view.fitAll()


def _has_document():
    return FreeCAD.ActiveDocument is not None


# ----------------------------------------------------------------------------- commands


class _Command:
    """Shared resources of the three commands; subclasses set the texts and Activated."""

    name = menu_text = tool_tip = ""

    def GetResources(self):
        return {"Pixmap": resources.icon(self.name), "MenuText": self.menu_text, "ToolTip": self.tool_tip}


class ImportProgramCommand(_Command):
    name = "Img2CAD_ImportProgram"
    menu_text = "Import CAD program…"
    tool_tip = "Build an Img2CAD program (*.img2cad.json) as an editable PartDesign model (one undo step)"

    def IsActive(self):
        return True

    def Activated(self):
        path = choose_file(self.menu_text.rstrip("…"), PROGRAM_FILTER)
        if not path:
            return
        doc = FreeCAD.ActiveDocument
        created = doc is None
        if created:
            stem = program.stem(path)
            doc = FreeCAD.newDocument(stem, stem)
        try:
            import_program(doc, path)
        except USER_ERRORS as e:
            if created:
                FreeCAD.closeDocument(doc.Name)
            report_error(IMPORT_TRANSACTION, failure_text(path, e))
            return
        fit_view(doc)


class _ExportCommand(_Command):
    """Find the model to write (the selected one; asked for when the document holds several
    and none is selected), ask for a file name, then write it with `export(doc, path, name)`."""

    def IsActive(self):
        return _has_document()

    def Activated(self):
        import FreeCADGui

        title = self.menu_text.rstrip("…")
        doc = FreeCAD.ActiveDocument
        try:
            selection = FreeCADGui.Selection.getSelection(doc.Name)
            name = model_name(doc, selection, lambda found: choose_model(title, found))
        except LookupError as e:
            report_error(title, e)
            return
        if not name:
            return
        path = choose_file(title, self.file_filter, save=True)
        if not path:
            return
        path = with_suffix(path, self.suffixes)
        try:
            self.export(doc, path, name)
        except USER_ERRORS as e:
            report_error(title, failure_text(path, e))


def choose_model(title, records):
    """Ask which of these models to export; its root name, or '' if cancelled."""
    from PySide import QtGui
    import FreeCADGui

    labels = {builder.root_label(r): r.Root for r in records}
    label, ok = QtGui.QInputDialog.getItem(FreeCADGui.getMainWindow(), title,
                                           "The document holds several Img2CAD models. Export which?",
                                           sorted(labels), 0, False)
    return labels[label] if ok else ""


class ExportProgramCommand(_ExportCommand):
    name = "Img2CAD_ExportProgram"
    menu_text = "Export CAD program…"
    tool_tip = "Save the selected Img2CAD model as it now is (cell edits, moves, added Pads and Pockets) as a program"
    file_filter, suffixes, export = PROGRAM_FILTER, (program.SUFFIX,), staticmethod(export_program)


class ExportStepCommand(_ExportCommand):
    name = "Img2CAD_ExportStep"
    menu_text = "Export STEP…"
    tool_tip = "Save the selected Img2CAD model as one STEP file with a product per body, placed as the view shows it"
    file_filter, suffixes, export = STEP_FILTER, (".step", ".stp"), staticmethod(export_step)


class ImageToCADCommand(_Command):
    name = "Img2CAD_ImageToCAD"
    menu_text = "Image to CAD…"
    tool_tip = "Photo of furniture -> candidates from the inference server -> an editable PartDesign model"

    def IsActive(self):
        import FreeCADGui

        return FreeCADGui.Control.activeDialog() is False

    def Activated(self):
        from . import taskpanel

        taskpanel.open_panel()


class StartServerCommand(_Command):
    name = "Img2CAD_StartServer"
    menu_text = "Start inference server"
    tool_tip = "Start the Img2CAD inference server with the Python interpreter set in the preferences"

    def IsActive(self):
        return True

    def Activated(self):
        from . import client, preferences

        try:
            connection, started = preferences.connect(start=True)
        except (client.ConnectionFailed, ValueError) as e:
            report_error(self.menu_text, e)
            return
        connection.close()
        FreeCAD.Console.PrintMessage("Img2CAD server %s at %s\n" % (
            "started" if started else "already running", connection.address))


class StopServerCommand(_Command):
    name = "Img2CAD_StopServer"
    menu_text = "Stop inference server"
    tool_tip = "Stop the running Img2CAD inference server (its models leave memory)"

    def IsActive(self):
        return True

    def Activated(self):
        from . import client, preferences

        try:
            connection, _ = preferences.connect(start=False)
            with connection:
                connection.call("shutdown", timeout=10)
        except (client.ConnectionFailed, client.ServerError, ValueError) as e:
            report_error(self.menu_text, e)
            return
        FreeCAD.Console.PrintMessage("Img2CAD server at %s stopped\n" % connection.address)


COMMANDS = {c.name: c for c in (ImageToCADCommand(), ImportProgramCommand(), ExportProgramCommand(),
                                ExportStepCommand(), StartServerCommand(), StopServerCommand())}
TOOLBAR = ["Img2CAD_ImageToCAD", "Img2CAD_ImportProgram", "Img2CAD_ExportProgram", "Img2CAD_ExportStep"]
MENU = TOOLBAR + ["Separator", "Img2CAD_StartServer", "Img2CAD_StopServer"]


def register():
    """Make the commands known to the GUI (called from the workbench's Initialize)."""
    import FreeCADGui

    for name, command in COMMANDS.items():
        FreeCADGui.addCommand(name, command)
