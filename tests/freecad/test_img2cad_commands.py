"""The workbench's add-on files and the logic behind its commands, under freecadcmd.

Run by `freecadcmd -t freecad_img2cad.selftest` (scripts/test.sh), with this checkout linked
as Mod/Img2CAD in FREECAD_USER_HOME, so Init.py has run.
"""

import glob
import json
import os
import shutil
import subprocess
import sys
import tempfile
import unittest

import FreeCAD
import Part

import freecad_img2cad
from freecad_img2cad import batch, builder, commands, importer, program

REPO = os.path.dirname(os.path.dirname(os.path.abspath(freecad_img2cad.__file__)))
EXAMPLES = sorted(glob.glob(os.path.join(REPO, "examples", "*" + program.SUFFIX)))
CHAIR = os.path.join(REPO, "examples", "chair" + program.SUFFIX)


def feature_counts(doc):
    types = [o.TypeId for o in doc.Objects]
    return types.count("PartDesign::Pad"), types.count("PartDesign::Pocket")


def expected_counts(prog):
    ops = [e.operation for p in prog.parts for e in p.extrusions]
    return len(ops) - ops.count("cut"), ops.count("cut")


def write_json(directory, name, data):
    path = os.path.join(directory, name)
    with open(path, "w", encoding="utf-8") as f:
        json.dump(data, f)
    return path


def rectangle(half_width, half_depth):
    corners = [(half_width, -half_depth), (half_width, half_depth), (-half_width, half_depth), (-half_width, -half_depth)]
    return {"start": [-half_width, -half_depth], "curves": [{"type": "line", "end": list(c)} for c in corners]}


def split_by_cut():
    """A valid program PartDesign cannot build: the cut slices the only slab, the seat, in two."""
    def extrusion(z, outline, distance, operation):
        return {"plane": {"origin": [0.0, 0.0, z], "rotation": [0.0, 0.0, 0.0]}, "profile": {"outer": outline},
                "extent": {"type": "one_sided", "distance": distance}, "operation": operation}

    seat = {"label": "seat", "instance": 0, "extrusions": [
        extrusion(430.0, rectangle(300.0, 300.0), 30.0, "new"), extrusion(420.0, rectangle(10.0, 400.0), 50.0, "cut")]}
    return {"format": program.FORMAT, "version": program.VERSION, "category": "chair", "parts": [seat]}


def assert_close_trees(case, a, b, where="program"):
    """Equal JSON trees, numbers equal to 1e-6 mm/deg (spreadsheets hold decimal text)."""
    if isinstance(a, dict):
        case.assertEqual(sorted(a), sorted(b), where)
        for k in a:
            assert_close_trees(case, a[k], b[k], "%s.%s" % (where, k))
    elif isinstance(a, list):
        case.assertEqual(len(a), len(b), where)
        for i, (x, y) in enumerate(zip(a, b)):
            assert_close_trees(case, x, y, "%s[%d]" % (where, i))
    elif isinstance(a, float) or isinstance(b, float):
        case.assertAlmostEqual(a, b, delta=1e-6, msg=where)
    else:
        case.assertEqual(a, b, where)


class AddonFilesTest(unittest.TestCase):
    def test_package_xml_parses_and_names_existing_icons(self):
        meta = FreeCAD.Metadata(os.path.join(REPO, "package.xml"))
        self.assertEqual(meta.Name, "Img2CAD")
        self.assertTrue(os.path.isfile(os.path.join(REPO, meta.Icon)), meta.Icon)
        (workbench,) = meta.Content["workbench"]
        self.assertEqual(workbench.Classname, "Img2CADWorkbench")
        self.assertEqual(workbench.Subdirectory, "./")
        self.assertTrue(workbench.supportsCurrentFreeCAD(), "freecadmin %s" % workbench.FreeCADMin)
        self.assertTrue(os.path.isfile(os.path.join(REPO, workbench.Subdirectory, workbench.Icon)), workbench.Icon)

    def test_every_command_icon_exists(self):
        self.assertEqual(sorted(commands.COMMANDS),
                         ["Img2CAD_ExportProgram", "Img2CAD_ExportStep", "Img2CAD_ImageToCAD",
                          "Img2CAD_ImportProgram", "Img2CAD_StartServer", "Img2CAD_StopServer"])
        for name, command in commands.COMMANDS.items():
            self.assertTrue(os.path.isfile(command.GetResources()["Pixmap"]), name)

    def test_init_registers_file_type_and_self_test(self):
        self.assertEqual(FreeCAD.getImportType("img2cad.json"), ["freecad_img2cad.importer"])
        self.assertEqual(FreeCAD.getExportType("img2cad.json"), ["freecad_img2cad.importer"])
        self.assertIn("freecad_img2cad.selftest", FreeCAD.__unit_test__)


class DocumentTest(unittest.TestCase):
    """Each test gets a fresh document that records undo, as in the GUI, and a scratch folder."""

    def setUp(self):
        self.doc = FreeCAD.newDocument("img2cad_test")
        self.doc.UndoMode = 1
        self.tmp = tempfile.mkdtemp(prefix="img2cad-test-")

    def tearDown(self):
        FreeCAD.closeDocument(self.doc.Name)
        shutil.rmtree(self.tmp, ignore_errors=True)


class ImportProgramTest(DocumentTest):
    def test_every_example_builds_in_one_undo_step(self):
        self.assertEqual(len(EXAMPLES), 4, EXAMPLES)
        for path in EXAMPLES:
            with self.subTest(example=os.path.basename(path)):
                model = commands.import_program(self.doc, path)
                self.assertEqual(self.doc.UndoNames, [commands.IMPORT_TRANSACTION])
                self.assertEqual(feature_counts(self.doc), expected_counts(program.load(path)))
                invalid = [o.Name for o in self.doc.Objects if "Invalid" in o.State]
                self.assertEqual(invalid, [])
                self.assertTrue(builder.fused_shape(model).isValid())
                self.doc.undo()
                self.assertEqual([o.Name for o in self.doc.Objects], [])
                self.doc.clearUndos()

    def test_malformed_program_names_file_and_field_and_changes_nothing(self):
        data = program.to_dict(program.load(CHAIR))
        data["parts"][2]["extrusions"][0]["extent"]["distance"] = -5
        path = write_json(self.tmp, "bad.img2cad.json", data)
        with self.assertRaises(program.ProgramError) as caught:
            commands.import_program(self.doc, path)
        self.assertIn(path, str(caught.exception))
        self.assertIn("parts[2].extrusions[0].extent.distance", str(caught.exception))
        self.assertEqual((self.doc.Objects, self.doc.UndoCount), ([], 0))

    def test_failed_build_leaves_document_unchanged_with_or_without_undo(self):
        # In a child freecadcmd: a crash there (FreeCAD 0.20 segfaults when aborting a
        # transaction that deleted spreadsheets) fails this test instead of the whole run.
        report = os.path.join(self.tmp, "report.json")
        code = "import sys; sys.path.insert(0, %r); import %s as t; t.failed_build_child(%r)" % (
            os.path.dirname(os.path.abspath(__file__)), __name__, report)
        child = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=120)
        self.assertTrue(os.path.exists(report), "FreeCAD died (exit code %d) after a failed import"
                        % child.returncode)
        with open(report, encoding="utf-8") as f:
            outcomes = json.load(f)
        for undo_mode, outcome in outcomes:
            with self.subTest(undo_mode=undo_mode):
                self.assertIn("seat_0", outcome["error"])
                self.assertEqual(outcome["after"], outcome["before"])
        self.assertEqual([o["before"]["undo_names"] for _, o in outcomes], [[commands.IMPORT_TRANSACTION], []])


def failed_build_child(report):
    """Import the chair, then a program that fails to build, with undo recorded (GUI) and not
    (freecadcmd's default); write what the document looked like afterwards and exit."""
    tmp = os.path.dirname(report)
    path = write_json(tmp, "split.img2cad.json", split_by_cut())
    outcomes = []
    for undo_mode in (1, 0):
        doc = FreeCAD.newDocument("failed_build")
        doc.UndoMode = undo_mode
        commands.import_program(doc, CHAIR)
        before = {"objects": sorted(o.Name for o in doc.Objects), "undo_names": doc.UndoNames}
        try:
            commands.import_program(doc, path)
            error = ""
        except builder.BuildError as e:
            error = str(e)
        after = {"objects": sorted(o.Name for o in doc.Objects), "undo_names": doc.UndoNames}
        outcomes.append((undo_mode, {"error": error, "before": before, "after": after}))
        FreeCAD.closeDocument(doc.Name)
    with open(report, "w", encoding="utf-8") as f:
        json.dump(outcomes, f)
    sys.stdout.flush()
    os._exit(0)


class ExportTest(DocumentTest):
    def test_export_program_round_trip(self):
        commands.import_program(self.doc, CHAIR)
        out = os.path.join(self.tmp, "again" + program.SUFFIX)
        commands.export_program(self.doc, out)
        assert_close_trees(self, program.to_dict(program.load(out)), program.to_dict(program.load(CHAIR)))
        self.assertEqual(os.listdir(self.tmp), [os.path.basename(out)])  # no temporary left

    def test_export_step_reads_back_with_same_volume(self):
        model = commands.import_program(self.doc, CHAIR)
        out = os.path.join(self.tmp, "chair.step")
        commands.export_step(self.doc, out)
        shape = Part.read(out)
        self.assertEqual(len(shape.Solids), len(model.bodies))  # one solid per body, overlaps kept
        volume = sum(b.Shape.Volume for b in model.bodies)
        self.assertAlmostEqual(shape.Volume, volume, delta=1e-5 * volume)  # STEP keeps ~7 digits
        fused = builder.fused_shape(model)
        for corner in ("XMin", "YMin", "ZMin", "XMax", "YMax", "ZMax"):
            self.assertAlmostEqual(getattr(shape.BoundBox, corner), getattr(fused.BoundBox, corner), delta=1e-3)

    def test_file_menu_importer_opens_and_exports(self):
        doc = importer.open(CHAIR)
        try:
            self.assertEqual(doc.Label, "chair")
            self.assertEqual(feature_counts(doc), expected_counts(program.load(CHAIR)))
            out = os.path.join(self.tmp, "from_menu")
            importer.export([doc.Objects[0]], out)
            self.assertEqual(program.load(out + program.SUFFIX).category, "chair")
        finally:
            FreeCAD.closeDocument(doc.Name)


class BatchTest(unittest.TestCase):
    def test_same_output_name_is_refused_for_the_second_program(self):
        tmp = tempfile.mkdtemp(prefix="img2cad-test-")
        try:
            twin = os.path.join(tmp, "twin")
            os.mkdir(twin)
            shutil.copy(CHAIR, twin)
            result = os.path.join(tmp, "results.jsonl")
            out = os.path.join(tmp, "out")
            code = batch.run([CHAIR, os.path.join(twin, "chair" + program.SUFFIX), "--out", out, "--result", result])
            with open(result, encoding="utf-8") as f:
                first, second = [json.loads(line) for line in f]
            self.assertEqual(code, 1)
            self.assertTrue(first["ok"], first)
            self.assertIn("same output name 'chair'", second["error"])
            self.assertEqual(sorted(os.listdir(out)), ["chair.FCStd", "chair.step"])
        finally:
            shutil.rmtree(tmp, ignore_errors=True)

    def test_bad_arguments_give_exit_code_2(self):
        self.assertEqual(batch.run(["--out"]), 2)
        self.assertEqual(batch.run([CHAIR]), 2)

    def test_environment_arguments_as_json_or_shell_words(self):
        old = os.environ.get(batch.ARGS_VARIABLE)
        try:
            os.environ[batch.ARGS_VARIABLE] = json.dumps(["a b.img2cad.json", "--out", "D"])
            self.assertEqual(batch.args_from_environment(), ["a b.img2cad.json", "--out", "D"])
            os.environ[batch.ARGS_VARIABLE] = "'a b.img2cad.json' --out D"
            self.assertEqual(batch.args_from_environment(), ["a b.img2cad.json", "--out", "D"])
            os.environ[batch.ARGS_VARIABLE] = "[1, 2]"
            self.assertRaises(batch.UsageError, batch.args_from_environment)
        finally:
            os.environ.pop(batch.ARGS_VARIABLE, None)
            if old is not None:
                os.environ[batch.ARGS_VARIABLE] = old


if __name__ == "__main__":
    unittest.main()
