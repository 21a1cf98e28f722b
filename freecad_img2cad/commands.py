"""The Img2CAD workbench commands and the plain functions behind them.

All the work is in `import_program`, `build_program`, `export_program` and `export_step`,
which need no GUI: the menu commands, File > Open, the headless batch converter and the
freecadcmd tests all run exactly the same code. The command classes only add file dialogs,
message boxes and view fitting.
"""

import os

import FreeCAD

from . import builder, program, readback, resources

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


def export_program(doc, path):
    """Read the (possibly edited) model in `doc` back into a program and save it atomically."""
    prog = readback.read_program(doc)
    program.save(prog, path)
    return prog


def export_step(doc, path):
    """Write the model in `doc` as one STEP file (atomically)."""
    model = builder.find_model(doc)
    builder.export_step(model, path)
    return model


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
    """Ask for a file name, then write the active model with `export(doc, path)`."""

    def IsActive(self):
        return _has_document()

    def Activated(self):
        title = self.menu_text.rstrip("…")
        path = choose_file(title, self.file_filter, save=True)
        if not path:
            return
        path = with_suffix(path, self.suffixes)
        try:
            self.export(FreeCAD.ActiveDocument, path)
        except USER_ERRORS as e:
            report_error(title, failure_text(path, e))


class ExportProgramCommand(_ExportCommand):
    name = "Img2CAD_ExportProgram"
    menu_text = "Export CAD program…"
    tool_tip = "Save the active Img2CAD model, with your spreadsheet edits, as a program file"
    file_filter, suffixes, export = PROGRAM_FILTER, (program.SUFFIX,), staticmethod(export_program)


class ExportStepCommand(_ExportCommand):
    name = "Img2CAD_ExportStep"
    menu_text = "Export STEP…"
    tool_tip = "Save the active Img2CAD model as one STEP file with a product per part"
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
