"""A document observer for Img2CAD models (registered by Init.py, so in the GUI and freecadcmd).

- After a recompute that breaks a model, it says in the report view (and the status bar)
  which part failed, why, and which of the cells that feed it changed since the model last
  recomputed cleanly, instead of FreeCAD's bare "Recompute failed!"; the view keeps the
  last valid shape until the cells are fixed, and it says that too.
- When the spreadsheet of a part's first instance is deleted (with its part), the copies
  that follow it keep their current numbers instead of breaking: their formulas become values.
- Before a recompute, a named constraint of a model's sketch that the user edited in the Sketcher
  (its expression cleared, or its value changed) is written back to the cells it is bound to, and
  bound again; when one of those cells is a formula (a copy's, a contact's, a named dimension's),
  the constraint is bound again unchanged and a message names the cell to edit instead.
- Before a recompute, a number typed into a rectangle's corner cell that follows another corner cell
  (which no sketch reads) is written into that cell, and the typed cell follows it again; when that
  cell is a formula, the typed cell gets its formula back and a message names the cell to edit.
- Either write-back is one undo step of cell values only: the bindings it restores stay, so an Undo
  of it gives back the model as it was before the user's edit, and nothing is taken a second time.

Imports nothing heavy: FreeCAD loads it at start-up.
"""

import json
import math
import re

import FreeCAD

from . import parameters, provenance

REFERENCE = re.compile(r"\b(Params_[A-Za-z0-9_]+)\.([A-Za-z_][A-Za-z0-9_]*)")
MAX_CELLS = 6  # cells named in one message
SKETCH_EDIT = "Img2CAD: Sketcher edit to cells"  # the undo step of a Sketcher write-back
CORNER_EDIT = "Img2CAD: corner typed into its rectangle"  # the undo step of a typed corner's write-back
VALUE_RTOL = 1e-9  # a constraint this close (relative) to what its cells give was not edited


class ModelWatcher:
    """FreeCAD calls the slot methods; all state is per model, keyed by document and record name.
    A clean recompute refreshes only the remembered values of the sheets it recomputed, so an
    edit of one cell costs the watcher little even in a large model."""

    def __init__(self):
        self.failing = {}  # (document, record) -> names of its objects that failed at the last recompute
        self.good_values = {}  # (document, record) -> {"Sheet.alias": value} at the last clean recompute
        self.recomputed = set()  # (document, sheet) of the sheets the running recompute has evaluated

    def slotRecomputedObject(self, obj):
        if obj.TypeId == "Spreadsheet::Sheet":
            self.recomputed.add((obj.Document.Name, obj.Name))

    def slotBeforeRecomputeDocument(self, doc):
        if doc.Transacting or doc.Restoring:
            return
        for record in provenance.records(doc):
            for take in (take_typed_corners, take_sketch_edits):
                try:
                    take(record)
                except Exception as e:  # whatever the document holds, the recompute goes on
                    FreeCAD.Console.PrintError("Img2CAD: the edits of %s were not written to its cells: %s\n"
                                               % (record.Label, e))

    def slotRecomputedDocument(self, doc):
        sheets = {s for d, s in self.recomputed if d == doc.Name}
        self.recomputed = {k for k in self.recomputed if k[0] != doc.Name}
        for record in provenance.records(doc):
            message = self.check(record, sheets)
            if message:
                report(message)

    def slotDeletedObject(self, obj):
        doc = obj.Document
        if obj.TypeId != "Spreadsheet::Sheet" or doc.Transacting or doc.Restoring:
            return  # undo, redo and aborted builds put back or take away whole models
        for record in provenance.records(doc):
            if any(s is not None and s.Name == obj.Name for s in record.Sheets):
                keep_values_of_copies(record, obj)

    def slotDeletedDocument(self, doc):
        for key in [k for k in self.failing if k[0] == doc.Name]:
            self.failing.pop(key)
            self.good_values.pop(key, None)

    def check(self, record, sheets=None):
        """The message about what newly failed in this model, or '' (also remembers the state).
        `sheets`: the names of the sheets just recomputed (None: all). A model met for the first
        time is only remembered: a failed build reports itself."""
        key = (record.Document.Name, record.Name)
        failed = failed_objects(record)
        seen = key in self.failing
        before = self.failing.get(key, set())
        self.failing[key] = {o.Name for o in failed}
        if not failed:
            values = self.good_values.setdefault(key, {})
            values.update(cell_values(record, None if not seen else sheets))
            return ""
        new = [o for o in failed if o.Name not in before]
        if not seen or not new:
            return ""
        return describe(record, new, self.good_values.get(key, {}))


def report(message):
    """The whole message in the report view; its first failure in the status bar."""
    FreeCAD.Console.PrintError(message + "\n")
    if FreeCAD.GuiUp:
        import FreeCADGui

        lines = message.splitlines()
        first = "Img2CAD: %s (see the report view)" % lines[1].strip() if len(lines) > 1 else lines[0]
        FreeCADGui.getMainWindow().statusBar().showMessage(first, 30000)


def failed_objects(record):
    """The model's sheets and generated objects that failed, in build order."""
    objects = [record.ModelSheet] + list(record.Sheets) + list(record.Generated)
    return [o for o in objects if o is not None and ("Invalid" in o.State or "Error" in o.State)]


def cell_values(record, sheets=None):
    """{"Sheet.alias": number or text} of every bound cell and the scale (of `sheets` only, if given)."""
    return {"%s.%s" % (sheet.Name, alias): _value(sheet, alias) for sheet, alias in bound_cells(record, sheets)}


def bound_cells(record, sheets=None):
    """(sheet, alias) of the model's scale and of every cell that holds a program number, under
    the alias it has now (the user may have renamed it); deleted sheets left out, and with
    `sheets` (names) only the cells of those."""
    doc = record.Document
    binding = _bindings(record)
    out = []
    if record.ModelSheet is not None and (sheets is None or record.ModelSheet.Name in sheets):
        out.append((record.ModelSheet, binding.get("scale", "scale")))
    for sheet_name, alias, address, _ in binding["cells"]:
        if sheets is not None and sheet_name not in sheets:
            continue
        sheet = doc.getObject(sheet_name)
        if sheet is not None and sheet.TypeId == "Spreadsheet::Sheet":
            out.append((sheet, sheet.getAlias(address) or alias))
    return out


_parsed = {}  # (document, record) -> (Bindings text, its JSON): it never changes after a build


def _bindings(record):
    key, text = (record.Document.Name, record.Name), record.Bindings
    if key not in _parsed or _parsed[key][0] != text:
        _parsed[key] = (text, json.loads(text))
    return _parsed[key][1]


def describe(record, failed, good_values):
    """What failed, why, and the cells behind it: one line per failing part."""
    root = record.Document.getObject(record.Root)
    lines = ["Img2CAD: the model %s did not recompute; the view keeps its last valid shape until this is "
             "fixed (or undone):" % (root.Label if root is not None else record.Root)]
    scale = _scale_problem(record)
    if scale:
        lines.append("  " + scale)
    parts = _by_part(record, failed)
    for part, objects in parts.items():
        first = objects[0]
        why = _reason(record, first)
        cells = _cells_behind(record, objects)
        changed = [c for c in cells if c in good_values and good_values[c] != _current(record, c)]
        shown = changed or cells
        named = ", ".join("%s = %s%s" % (c, _text(_current(record, c)),
                                          " (was %s)" % _text(good_values[c]) if c in changed else "")
                          for c in shown[:MAX_CELLS]) + (", ..." if len(shown) > MAX_CELLS else "")
        lines.append("  %s: %s failed: %s%s" % (part, ", ".join(o.Label for o in objects), why,
                                               "; %s: %s" % ("changed cells" if changed else "its cells", named)
                                               if named else ""))
    return "\n".join(lines)


def keep_values_of_copies(record, sheet):
    """Turn every formula of the model's other sheets that reads `sheet` into its current value,
    and leave the parts it carried where they are (their placements stop following it)."""
    prefix = sheet.Name + "."
    for other, alias in bound_cells(record):
        if other.Name != sheet.Name and prefix in other.getContents(alias):
            value = _value(other, alias)
            if isinstance(value, float):
                other.set(alias, parameters.number_text(value))
    for container in record.Containers:
        for path, expression in container.ExpressionEngine:
            if prefix in expression:
                container.setExpression(path, None)


# ----------------------------------------------------------------------------- Sketcher edits


class _Edit:
    """A named constraint the user changed: what it is bound to and the value they gave it (both in the
    expression's units: mm, or degrees for an angle)."""

    def __init__(self, sketch, name, expression, moves, wanted):
        self.sketch, self.name, self.expression, self.moves, self.wanted = sketch, name, expression, moves, wanted
        self.given = _evaluate(sketch, expression)  # what its cells give

    @property
    def changed(self):
        return abs(self.wanted - self.given) > VALUE_RTOL * max(1.0, abs(self.given))


def take_sketch_edits(record):
    """Write the Sketcher edits of the model's touched sketches back to their cells: each constraint is bound
    again, then every cell an edit moves (plain numbers only) moves by the difference, summed over the edits,
    each read from the cells as they were (one undo step, see `_write_step`). Differences of a constraint
    that kept its expression count only while no cell edit waits for this recompute."""
    touched = list(_touched_sketches(record))
    if not touched:
        return
    trusted = not any("Touched" in s.State for s in [record.ModelSheet] + list(record.Sheets) if s is not None)
    now = _as_now(record)
    edits = [e for sketch, entries in touched for e in _sketch_edits(sketch, entries, trusted, now)]
    if not edits:
        return
    doc = record.Document
    moves = {}  # "Sheet.alias" -> difference to add
    for edit in edits:
        _add_moves(record, edit, moves)
        edit.sketch.setExpression(".Constraints." + edit.name, edit.expression)
    writes = []
    for reference, difference in moves.items():
        sheet_name, alias = reference.split(".", 1)
        sheet = doc.getObject(sheet_name)
        writes.append((sheet, alias, _value(sheet, alias) + difference))
    _write_step(doc, SKETCH_EDIT, writes)


def _touched_sketches(record):
    """(sketch, its bound constraints as built) of the model's sketches that changed since the last recompute."""
    doc = record.Document
    for name, entries in _bindings(record).get("sketches", {}).items():
        sketch = doc.getObject(name)
        if sketch is not None and sketch.TypeId == "Sketcher::SketchObject" and "Touched" in sketch.State:
            yield sketch, entries


def _sketch_edits(sketch, entries, trusted, now):
    """The edits of one sketch: its named constraints without their expression or, when `trusted`, with
    a value other than their cells give (or bound to another expression of another value). `now` gives
    the cells' aliases as they are now. A constraint the user deleted or renamed is no longer followed."""
    bound = dict(sketch.ExpressionEngine)
    constraints = {c.Name: c for c in sketch.Constraints if c.Name}
    for name, built, moves in entries:
        constraint = constraints.get(name)
        current = bound.get(".Constraints." + name)
        if constraint is None or (current is not None and not trusted):
            continue
        ours = now(built)
        wanted = _evaluate(sketch, current) if current not in (None, ours) else \
            math.degrees(constraint.Value) if constraint.Type == "Angle" else constraint.Value
        edit = _Edit(sketch, name, ours, [now(m) for m in moves], wanted)
        if current is None or edit.changed:
            yield edit


def _add_moves(record, edit, moves):
    """Add the edit's cell moves to `moves`, or refuse it (report naming the cell) when a cell is no number."""
    if not edit.changed:
        return
    for reference in edit.moves:
        sheet_name, alias = reference.split(".", 1)
        why = _not_an_input(record, record.Document.getObject(sheet_name), alias)
        if why:
            refuse("Img2CAD: the Sketcher edit of %s in %s is undone: %s" % (edit.name, edit.sketch.Label, why))
            return
    own = edit.moves[0]
    slope = _slope(edit, own)
    if abs(slope) < 1e-12:
        refuse("Img2CAD: the Sketcher edit of %s in %s is undone: its value does not follow %s"
               % (edit.name, edit.sketch.Label, own))
        return
    for reference in edit.moves:
        moves[reference] = moves.get(reference, 0.0) + (edit.wanted - edit.given) / slope
    FreeCAD.Console.PrintMessage("Img2CAD: %s of %s = %g written to %s\n"
                                % (edit.name, edit.sketch.Label, edit.wanted, ", ".join(edit.moves)))


def _slope(edit, own):
    """How much the edit's expression grows per unit of cell `own` (it is linear in it). The step is
    a whole unit, which keeps round numbers round, taken back where a guard refuses it (a rectangle
    that would turn inside out); 0 when neither way evaluates."""
    for step in (1, -1):
        probe = re.sub(r"\b%s\b" % re.escape(own), "(%s %+d)" % (own, step), edit.expression)
        try:
            return (_evaluate(edit.sketch, probe) - edit.given) / step
        except Exception:  # FreeCAD's Base.FreeCADError: the guard's 1 / 0
            continue
    return 0.0


def _not_an_input(record, sheet, alias):
    """Why an edit cannot be written into the cell, naming it and the input cells to edit instead
    (where its formula leads); '' for a plain number."""
    if sheet is None or sheet.TypeId != "Spreadsheet::Sheet" or not sheet.getCellFromAlias(alias):
        return "its cell %s is gone" % alias
    content = sheet.getContents(alias)
    if content.startswith("="):
        row = re.sub(r"^[A-Z]+", "", sheet.getCellFromAlias(alias))
        note = sheet.getContents("C" + row) or "is a formula"
        found = []
        _add_with_sources(record, "%s.%s" % (sheet.Name, alias), found)
        inputs = [c for c in found[1:] if not _contents(record, c).startswith("=")][:MAX_CELLS]
        return "%s %s (formula %s): edit %s instead" % (alias, note, content, " or ".join(inputs) or "that formula")
    if not isinstance(_value(sheet, alias), float):
        return "%s.%s holds %s, not a number" % (sheet.Name, alias, _text(_value(sheet, alias)))
    return ""


def _as_now(record):
    """A function of a text that names the model's bound cells under their built aliases: the text
    with the aliases the cells have now (users may rename them)."""
    doc = record.Document
    address = {(s, a): where for s, a, where, _ in _bindings(record)["cells"]}

    def renamed(match):
        sheet = doc.getObject(match.group(1))
        where = address.get(match.groups())
        alias = sheet.getAlias(where) if sheet is not None and where else None
        return "%s.%s" % (match.group(1), alias or match.group(2))

    return lambda text: REFERENCE.sub(renamed, text)


def _contents(record, reference):
    sheet_name, alias = reference.split(".", 1)
    sheet = record.Document.getObject(sheet_name)
    return sheet.getContents(alias) if sheet is not None else ""


def _evaluate(obj, expression):
    value = obj.evalExpression(expression)
    return float(getattr(value, "Value", value))


def refuse(message):
    """A refused edit: the report view and status bar (see `report`) and, in the GUI, a message box
    once the running recompute is over."""
    report(message)
    if FreeCAD.GuiUp:
        import FreeCADGui
        from PySide import QtCore, QtGui

        QtCore.QTimer.singleShot(0, lambda: QtGui.QMessageBox.warning(FreeCADGui.getMainWindow(), "Img2CAD", message))


# ----------------------------------------------------------------------------- typed corners


def take_typed_corners(record):
    """Take a number typed into a rectangle's corner cell that follows another (`parameters.rectangle_followers`)
    as the user meant it, moving that side: no sketch reads the cell, so the number would only be ignored (and
    the model stop reading back). The number goes into the corner cell it follows (one undo step, see
    `_write_step`) and the cell follows that again; when that corner cell is a formula, the typed cell gets its
    formula back and a message names the cell to edit. In a copy the corner's formula is its link to the first
    instance, which the number unlinks, as a number typed into any cell of a copy does."""
    doc, now = record.Document, _as_now(record)
    writes = []
    for sheet_name, follower, corner, formula, copy in _bindings(record).get("rectangles", ()):
        sheet = doc.getObject(sheet_name)
        if sheet is not None and sheet.TypeId == "Spreadsheet::Sheet" and "Touched" in sheet.State:
            follower, corner = (now("%s.%s" % (sheet_name, a)).split(".", 1)[1] for a in (follower, corner))
            write = _typed_corner(record, sheet, follower, corner, now(formula), copy)
            writes += [write] if write else []
    _write_step(doc, CORNER_EDIT, writes)


def _typed_corner(record, sheet, follower, corner, formula, copy):
    """(sheet, corner alias, number) to write when a number was typed into cell `follower`, which follows
    `corner` (aliases as they are now; `formula` its formula as built); None when nothing was typed there
    or it cannot be taken."""
    content = sheet.getContents(follower) if sheet.getCellFromAlias(follower) else ""
    number = _number(content.lstrip("="))  # FreeCAD stores "1 cm" as "=1cm"
    if not content or (content.startswith("=") and number is None):
        return None  # a formula: the built one, or the user's own
    why = "%s is no number" % content if number is None else _corner_taken(record, sheet, corner, copy)
    if why:
        sheet.set(follower, formula)
        refuse("Img2CAD: what was typed into %s.%s is undone: that cell stands for its rectangle's corner %s, "
               "and %s" % (sheet.Name, follower, corner, why))
        return None
    sheet.set(follower, "=%s.%s" % (sheet.Name, corner))
    FreeCAD.Console.PrintMessage("Img2CAD: %s.%s = %g written to its rectangle's corner %s\n"
                                 % (sheet.Name, follower, number, corner))
    return sheet, corner, number


def _corner_taken(record, sheet, corner, copy):
    """Why a typed number cannot go into the corner cell, or '' (a copy's formula is its link, see above)."""
    if copy and sheet.getCellFromAlias(corner) and sheet.getContents(corner).startswith("="):
        return ""
    return _not_an_input(record, sheet, corner)


def _number(content):
    """The number a cell's typed content reads (mm for a length), or None for text or a formula of cells."""
    try:
        return float(FreeCAD.Units.Quantity(content).Value)
    except (ValueError, RuntimeError):
        return None


# ----------------------------------------------------------------------------- helpers


def _write_step(doc, name, writes):
    """Write the (sheet, alias, number) `writes` as one undo step `name` (or into the transaction already open).
    What the caller bound again before (an expression, a formula) stays out of the step, as no transaction
    was open: an Undo of the step puts the old numbers back under those bindings, which is the model as it was
    before the user's edit, and leaves the watcher nothing to take again. (FreeCAD 0.20 cannot add the step to
    the user's own: that is committed before the recompute; the user's step, undone after it, changes nothing.)"""
    if not writes:
        return
    own = bool(doc.UndoMode) and not doc.HasPendingTransaction
    if own:
        doc.openTransaction(name)
    try:
        for sheet, alias, value in writes:
            sheet.set(alias, parameters.number_text(value))
    finally:
        if own:
            doc.commitTransaction()


def _value(sheet, alias):
    try:
        value = sheet.get(alias)
    except (ValueError, RuntimeError) as e:
        return str(e)
    value = getattr(value, "Value", value)
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else str(value)


def _current(record, reference):
    sheet_name, alias = reference.split(".", 1)
    sheet = record.Document.getObject(sheet_name)
    return _value(sheet, alias) if sheet is not None else "deleted"


def _text(value):
    if isinstance(value, float):
        return "%g" % value
    return value.splitlines()[0] if value else "''"


def _scale_problem(record):
    sheet = record.ModelSheet
    scale = _value(sheet, _bindings(record).get("scale", "scale")) if sheet is not None else None
    if isinstance(scale, float) and scale <= 0:
        return "%s.scale is %g: the scale must be above 0 (every length is multiplied by it)" % (sheet.Name, scale)
    return ""


def _by_part(record, failed):
    """{part name: its failing objects}, sheets and features alike, in build order."""
    names = [p["label"] + "_%d" % p["instance"] for p in json.loads(record.Program)["parts"]]
    layout = _bindings(record).get("parts")
    owner = {}
    if layout:
        for name, entry in zip(names, layout):
            owner[entry["sheet"]] = name
            owner.update({n: name for n, _ in entry["features"]})
    out = {}
    for obj in failed:
        if obj.Name == record.ModelSheet.Name and _scale_problem(record):
            continue  # said on its own line
        out.setdefault(owner.get(obj.Name, obj.Label), []).append(obj)
    return out


def _reason(record, obj):
    text = " ".join(obj.getStatusString().split())
    if obj.TypeId == "Spreadsheet::Sheet":
        bad = [(a, _value(s, a)) for s, a in bound_cells(record) if s.Name == obj.Name]
        bad = ["%s: %s" % (a, v) for a, v in bad if isinstance(v, str) and v.startswith("ERR")]
        if bad:
            text = "; ".join(b.splitlines()[0] for b in bad[:MAX_CELLS])
    elif obj.TypeId == "Sketcher::SketchObject" and "by zero in expression: 1 / 0" in text:
        text = "a rectangle's width or height would change sign (a corner moved past the opposite side)"
    return " ".join(text.split())


def _cells_behind(record, objects):
    """"Sheet.alias" of every cell the objects' expressions read, and the cells those formulas read."""
    found = []
    for obj in objects:
        expressions = [e for _, e in obj.ExpressionEngine] if obj.TypeId != "Spreadsheet::Sheet" else \
            [s.getContents(a) for s, a in bound_cells(record) if s.Name == obj.Name]
        for text in expressions:
            for sheet_name, alias in REFERENCE.findall(text):
                _add_with_sources(record, "%s.%s" % (sheet_name, alias), found)
    return found


def _add_with_sources(record, reference, found):
    if reference in found:
        return
    found.append(reference)
    sheet_name, alias = reference.split(".", 1)
    sheet = record.Document.getObject(sheet_name)
    if sheet is None or sheet.TypeId != "Spreadsheet::Sheet":
        return
    try:
        content = sheet.getContents(alias)
    except (ValueError, RuntimeError):
        return
    for source_sheet, source_alias in REFERENCE.findall(content) if content.startswith("=") else ():
        _add_with_sources(record, "%s.%s" % (source_sheet, source_alias), found)
    for own in re.findall(r"\b([a-z][a-z0-9_]*)\b", content[1:]) if content.startswith("=") else ():
        if own != alias and sheet.getCellFromAlias(own):  # a cell of the same sheet (scale, a turn)
            _add_with_sources(record, "%s.%s" % (sheet_name, own), found)


watcher = None


def watch():
    """Register the observer once per FreeCAD session."""
    global watcher
    if watcher is None:
        watcher = ModelWatcher()
        FreeCAD.addDocumentObserver(watcher)
    return watcher
