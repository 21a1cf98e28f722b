"""The provenance object: what Img2CAD built, stored inside the document.

An ``App::FeaturePython`` holding the program JSON (its structure is what the
read-back needs), the cell bindings, and global links to the generated objects,
so a saved FCStd can be found, read back and re-exported later. Files store the
proxy as ``freecad_img2cad.provenance.Provenance``: never rename either.
"""

import json

FORMAT = "img2cad-provenance"
FORMAT_VERSION = 4  # 2: Bindings also names each part's objects ("parts"), so deletions can be told apart;
# 3: and each sketch's named constraints ("sketches"), so Sketcher edits reach the cells;
# 4: and the rectangle corner cells that follow another ("rectangles"), so a number typed there reaches it
GROUP = "Img2CAD"

_PROPERTIES = (
    ("App::PropertyString", "Img2CADFormat", "marks this object as an Img2CAD provenance record"),
    ("App::PropertyInteger", "FormatVersion", "version of this record's layout"),
    ("App::PropertyString", "Program", "the program as built (JSON, unscaled)"),
    ("App::PropertyString", "Bindings", "which spreadsheet cell holds which program field (JSON)"),
    ("App::PropertyString", "Root", "name of the model's root group"),
    ("App::PropertyLinkGlobal", "ModelSheet", "the model-level spreadsheet (scale)"),
    ("App::PropertyLinkListGlobal", "Sheets", "per-part spreadsheets, in program order"),
    ("App::PropertyLinkListGlobal", "Containers", "per-part App::Part containers, in program order"),
    ("App::PropertyLinkListGlobal", "Bodies", "every PartDesign body"),
    ("App::PropertyIntegerList", "BodyParts", "program part index of each body"),
    ("App::PropertyLinkListGlobal", "Generated", "every sketch, pad and pocket"),
)


class Provenance:
    """Proxy of the record. Stateless: everything lives in the object's properties."""

    def __init__(self, obj):
        for kind, name, doc in _PROPERTIES:
            obj.addProperty(kind, name, GROUP, doc)
            obj.setEditorMode(name, 1)  # read-only in the property editor
        obj.Img2CADFormat = FORMAT
        obj.FormatVersion = FORMAT_VERSION
        obj.Proxy = self

    def execute(self, obj):
        """Nothing to compute: the record only describes other objects."""

    def __getstate__(self):
        return None

    def __setstate__(self, state):
        return None

    def dumps(self):
        return None

    def loads(self, state):
        return None


def create(doc, name="Img2CAD_provenance"):
    obj = doc.addObject("App::FeaturePython", name)
    Provenance(obj)
    return obj


def is_provenance(obj):
    """True for a record made by `create`, even when its proxy module could not be loaded."""
    return obj.TypeId == "App::FeaturePython" and "Img2CADFormat" in obj.PropertiesList \
        and obj.Img2CADFormat == FORMAT


def records(doc):
    """The provenance records of every Img2CAD model in `doc`."""
    return [o for o in doc.Objects if is_provenance(o)]


def bindings(obj):
    """The decoded Bindings property: {"model_sheet": name, "scale": alias, "cells": [[sheet, alias,
    address, paths]...], "parts": [{"container", "sheet", "bodies": [names], "features": [[name,
    extrusion index]...]} per program part] (version 2 on), "sketches": {sketch name: [[constraint
    name, expression, ["Sheet.alias" an edit moves, its own cell first]]...]} (version 3 on), "rectangles":
    [[sheet, follower alias, corner alias, formula as built, copy]...] (version 4 on, see
    parameters.rectangle_followers)}."""
    return json.loads(obj.Bindings)
