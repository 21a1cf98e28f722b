"""File > Open, File > Import and File > Export for *.img2cad.json (registered in Init.py).

FreeCAD calls these module functions by name; they delegate to the same functions as the
workbench commands, so a program opened from the File menu is built in one undo step too.
"""

import FreeCAD

from . import commands, program


def open(filename):
    """File > Open: a new document named after the program, holding its model."""
    stem = program.stem(filename)
    doc = FreeCAD.newDocument(stem, stem)
    try:
        commands.import_program(doc, filename)
    except BaseException:
        FreeCAD.closeDocument(doc.Name)
        raise
    return doc


def insert(filename, docname):
    """File > Import: add the program's model to the document `docname`."""
    doc = FreeCAD.getDocument(docname)
    commands.import_program(doc, filename)
    return doc


def export(objects, filename):
    """File > Export: the program read back from the document the selected objects belong to."""
    docs = {o.Document.Name: o.Document for o in objects}
    if len(docs) != 1:
        raise ValueError("select objects of exactly one document to export an Img2CAD program "
                         "(got %d documents)" % len(docs))
    commands.export_program(docs.popitem()[1], commands.with_suffix(filename, (program.SUFFIX,)))
