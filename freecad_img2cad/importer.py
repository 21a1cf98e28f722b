"""File > Open, File > Import and File > Export for *.img2cad.json (registered in Init.py).

FreeCAD calls these module functions by name; they delegate to the same functions as the
workbench commands, so a program opened from the File menu is built in one undo step too.

FreeCAD 0.20 picks the importer of a file named on the command line, dropped on the
window or given to `FreeCAD.loadFile` by its last suffix only, "json", and takes the first
module registered for it: FEM's mesh importer. (File > Open tries the whole suffix,
"img2cad.json", first.) So Init.py also hands FEM's *.json entry to this module with
`FreeCAD.changeImportModule`, and every file that is not an Img2CAD program goes on to
the module that had the entry. Imports stay light: Init.py loads this module at start-up.
"""

import importlib

import FreeCAD

SUFFIX = ".img2cad.json"  # program.SUFFIX, without importing the program model at start-up
FILTER = "Img2CAD program (*%s)" % SUFFIX
# The filters registered for *.json before Img2CAD, as their modules' Init.py spell them.
JSON_FILTERS = {"feminout.importYamlJsonMesh": "FEM mesh YAML/JSON (*.meshyaml *.meshjson *.yaml *.json)"}

displaced = None  # the module whose *.json entry this one took over; it gets every other file


def claim_json_suffix():
    """Become the first importer of *.json, passing other files on; True when this module is.

    Only the filters in JSON_FILTERS can be taken over (changeImportModule needs the exact
    filter text, and FreeCAD lists none)."""
    global displaced
    modules = FreeCAD.getImportType("json")
    if modules and modules[0] == __name__:
        return True
    if not modules or modules[0] not in JSON_FILTERS:
        return False
    FreeCAD.changeImportModule(JSON_FILTERS[modules[0]], modules[0], __name__)
    if FreeCAD.getImportType("json")[0] != __name__:
        return False
    displaced = modules[0]
    return True


def is_program(filename):
    return str(filename).lower().endswith(SUFFIX)


def open(filename):
    """File > Open: a new document named after the program, holding its model."""
    if not is_program(filename):
        return _passed_on().open(filename)
    from . import commands, program

    stem = program.stem(filename)
    doc = FreeCAD.newDocument(stem, stem)
    try:
        commands.import_program(doc, filename)
    except BaseException:
        FreeCAD.closeDocument(doc.Name)
        raise
    return doc


def insert(filename, docname):
    """File > Import: add the program's model to the document `docname` (FreeCAD.loadFile
    without a document passes '': then a new document, as File > Open)."""
    if not is_program(filename):
        return _passed_on().insert(filename, docname)
    if not docname:
        return open(filename)
    from . import commands

    doc = FreeCAD.getDocument(docname)
    commands.import_program(doc, filename)
    return doc


def export(objects, filename):
    """File > Export: the program of the model the selected objects belong to (the document's
    only model when they belong to none)."""
    from . import commands

    docs = {o.Document.Name: o.Document for o in objects}
    if len(docs) != 1:
        raise ValueError("select objects of exactly one document to export an Img2CAD program "
                         "(got %d documents)" % len(docs))
    doc = docs.popitem()[1]
    commands.export_program(doc, commands.with_suffix(filename, (SUFFIX,)), commands.model_name(doc, objects))


def _passed_on():
    """The importer that had the *.json entry before this module, for files that are no program."""
    if displaced is None:
        raise ValueError("not an Img2CAD program (*%s) and no other importer reads it" % SUFFIX)
    return importlib.import_module(displaced)
