"""Edited FreeCAD model -> program: the spreadsheet values written back into the
structure stored in the model's provenance record.

Each bound cell is found by its alias (so moved rows still work) or, when the
user renamed the alias, by its address. Lengths are multiplied by the model
sheet's ``scale``; plane angles beyond a full turn are wrapped into (-180, 180]. The result is validated; a bad edit is reported with the cell
that holds it.
"""

import json
import math

from . import builder, parameters, program, provenance


def read_program(doc, name=None):
    """The program with the current cell values of the model in `doc` (see builder.find_model)."""
    model = builder.find_model(doc, name)
    data = json.loads(model.provenance.Program)
    binding = provenance.bindings(model.provenance)
    sheets = {s.Name: s for s in model.sheets.values()}
    sheets[model.model_sheet.Name] = model.model_sheet
    if any("Touched" in s.State for s in sheets.values()):
        doc.recompute()  # cells edited but not yet evaluated
    where = {}  # program field path -> "Sheet.alias", for error messages
    for sheet_name, alias, address, paths in binding["cells"]:
        if sheet_name not in sheets:
            raise program.ProgramError("%s.%s" % (sheet_name, alias), "the spreadsheet is missing from the model")
        value = _cell_number(sheets[sheet_name], alias, address)
        if any(".plane.rotation[" in path for path in paths) and abs(value) > 360.0:
            value = math.remainder(value, 360.0)  # turned copies can pass a full turn
        for path in paths:
            parameters.assign(data, path, value)
            where[path] = "%s.%s" % (sheet_name, alias)
    scale_place = "%s.%s" % (model.model_sheet.Name, binding["scale"])
    scale = _cell_number(model.model_sheet, binding["scale"], "B%d" % parameters.FIRST_ROW)
    try:
        prog = program.from_dict(data)
        return prog if scale == 1.0 else program.scaled(prog, scale)
    except program.ProgramError as e:
        place = scale_place if e.path == "scale" else _cells_at(where, e.path)
        if not place:
            raise
        raise program.ProgramError("%s (%s)" % (place, e.path), e.reason) from None


def _cells_at(where, path):
    """The cell holding field `path`, or the cells of the fields under it (a loop, an extrusion)."""
    if path in where:
        return where[path]
    inside = sorted({cell for p, cell in where.items() if p.startswith(path + ".") or p.startswith(path + "[")})
    return ", ".join(inside[:4]) + (", ..." if len(inside) > 4 else "")


def _cell_number(sheet, alias, address):
    """The number in a cell, by alias or else by address; a clear error when it is not a number."""
    cell = sheet.getCellFromAlias(alias) or address
    place = "%s.%s" % (sheet.Name, alias)
    try:
        value = sheet.get(cell)
    except (ValueError, RuntimeError) as e:
        raise program.ProgramError(place, "cannot read cell %s (%s)" % (cell, e)) from None
    value = getattr(value, "Value", value)  # a Quantity when the user typed a unit
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise program.ProgramError(place, "cell %s holds %r, not a number" % (cell, value))
    return float(value)
