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


def seat_with_cut(cut_half_width, cut_half_depth):
    """A square seat and one cut through it."""
    def extrusion(z, outline, distance, operation):
        return {"plane": {"origin": [0.0, 0.0, z], "rotation": [0.0, 0.0, 0.0]}, "profile": {"outer": outline},
                "extent": {"type": "one_sided", "distance": distance}, "operation": operation}

    seat = {"label": "seat", "instance": 0, "extrusions": [
        extrusion(430.0, rectangle(300.0, 300.0), 30.0, "new"),
        extrusion(420.0, rectangle(cut_half_width, cut_half_depth), 50.0, "cut")]}
    return {"format": program.FORMAT, "version": program.VERSION, "category": "chair", "parts": [seat]}


def split_by_cut():
    """A valid program one PartDesign Body cannot hold: the cut slices the seat in two."""
    return seat_with_cut(10.0, 400.0)


def cut_away():
    """A valid program no builder can make a solid of: the cut removes the whole seat."""
    return seat_with_cut(400.0, 400.0)


def delete_part(doc, container):
    """Delete an App::Part with everything in it, as the tree's Delete with its content does."""
    inside = [o for o in container.OutListRecursive if container in _ancestors(o)]
    names = [o.Name for o in sorted(inside, key=lambda o: -len(_ancestors(o)))] + [container.Name]
    for name in names:
        if doc.getObject(name) is not None:
            doc.removeObject(name)
    doc.recompute()


def delete_body(doc, body):
    """Delete a Body and its features, as the tree's Delete does."""
    for name in [o.Name for o in body.Group] + [body.Name]:
        doc.removeObject(name)
    doc.recompute()


def _ancestors(obj):
    out, parent = [], obj.getParentGeoFeatureGroup() or obj.getParentGroup()
    while parent is not None:
        out.append(parent)
        parent = parent.getParentGeoFeatureGroup() or parent.getParentGroup()
    return out


def step_boxes(path):
    """Sorted bounding boxes (rounded to 0.01 mm) of the solids in a STEP file."""
    return sorted(tuple(round(v, 2) for v in (b.XMin, b.YMin, b.ZMin, b.XMax, b.YMax, b.ZMax))
                  for b in (s.BoundBox for s in Part.read(path).Solids))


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

    def test_a_part_its_cut_splits_builds_in_one_undo_step(self):
        path = write_json(self.tmp, "split.img2cad.json", split_by_cut())
        model = commands.import_program(self.doc, path)
        self.assertEqual(self.doc.UndoNames, [commands.IMPORT_TRANSACTION])
        (seat,) = model.bodies
        self.assertEqual(len(seat.Shape.Solids), 2)
        self.assertAlmostEqual(seat.Shape.Volume, (600 * 600 - 20 * 600) * 30, delta=1e-3)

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
    path = write_json(tmp, "cut_away.img2cad.json", cut_away())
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
        exported = program.load(out)
        self.assertEqual(exported.attachments, builder.contacts_of(program.load(CHAIR)))  # the contacts it kept
        assert_close_trees(self, dict(program.to_dict(exported), attachments=None),
                           dict(program.to_dict(program.load(CHAIR)), attachments=None))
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

    def test_both_exports_leave_out_deleted_parts(self):
        model = commands.import_program(self.doc, CHAIR)
        delete_part(self.doc, model.part_containers[-1])  # stretcher_2, its App::Part with all in it
        delete_body(self.doc, model.part_bodies["leg_2"][0])  # only the body of another
        prog = commands.export_program(self.doc, os.path.join(self.tmp, "left.img2cad.json"))
        self.assertNotIn("stretcher_2", [p.name for p in prog.parts])
        self.assertNotIn("leg_2", [p.name for p in prog.parts])
        self.assertEqual(len(prog.parts), len(program.load(CHAIR).parts) - 2)
        step = os.path.join(self.tmp, "left.step")
        commands.export_step(self.doc, step)
        self.assertEqual(len(Part.read(step).Solids), len(program.load(CHAIR).parts) - 2)

    def test_deleting_the_first_leg_keeps_the_copies_where_they_are(self):
        model = commands.import_program(self.doc, CHAIR)
        delete_part(self.doc, model.part_containers[1])  # leg_0, whose cells the other legs read
        self.assertEqual([o.Label for o in self.doc.Objects if "Invalid" in o.State], [])
        prog = commands.export_program(self.doc, os.path.join(self.tmp, "three_legs.img2cad.json"))
        original = program.load(CHAIR)
        self.assertEqual([p.name for p in prog.parts], [p.name for p in original.parts if p.name != "leg_0"])
        for k in (1, 2, 3):
            assert_close_trees(self, program.to_dict(prog)["parts"][k],
                               program.to_dict(original)["parts"][k + 1], "leg_%d" % k)

    def test_step_export_shows_a_moved_app_part_where_the_view_does(self):
        model = commands.import_program(self.doc, CHAIR)
        seat = model.part_containers[0]
        before = step_boxes(self._step())
        seat.Placement = FreeCAD.Placement(FreeCAD.Vector(0, 0, 100), FreeCAD.Rotation())
        self.doc.recompute()
        after = step_boxes(self._step())
        moved = [b for b in after if b not in before]
        self.assertEqual(len(moved), 1)
        self.assertAlmostEqual(moved[0][2], 430 + 100, delta=0.01)

    def _step(self):
        path = os.path.join(self.tmp, "x.step")
        commands.export_step(self.doc, path)
        return path

    def test_exports_write_the_selected_model_of_two(self):
        first = commands.import_program(self.doc, CHAIR)
        second = commands.import_program(self.doc, EXAMPLES[0])  # the cabinet
        out = os.path.join(self.tmp, "picked" + program.SUFFIX)
        for objects in ([], [first.sheets["seat_0"], second.bodies[0]]):
            with self.assertRaises(LookupError) as caught:
                commands.export_program(self.doc, out, commands.model_name(self.doc, objects))
            self.assertIn(first.root.Label, str(caught.exception))
            self.assertIn(second.root.Label, str(caught.exception))
        name = commands.model_name(self.doc, [second.provenance.Generated[3]])
        self.assertEqual(commands.export_program(self.doc, out, name).category, "storagefurniture")
        self.assertEqual(commands.export_step(self.doc, os.path.join(self.tmp, "p.step"), name).root, second.root)
        importer.export([first.part_containers[2]], out)
        self.assertEqual(program.load(out).category, "chair")
        self.assertEqual(commands.model_name(self.doc, [], ask=lambda records: records[1].Root), second.root.Name)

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


class JsonFilesTest(DocumentTest):
    """chair.img2cad.json by its last suffix, "json": the command line and FreeCAD.loadFile."""

    def documents(self):
        return set(FreeCAD.listDocuments())

    def test_img2cad_takes_the_json_entry_and_passes_other_json_files_on(self):
        self.assertEqual(FreeCAD.getImportType("json")[0], "freecad_img2cad.importer")
        self.assertEqual(importer.displaced, "feminout.importYamlJsonMesh")

    def test_load_file_opens_a_program_in_a_new_document(self):
        before = self.documents()
        FreeCAD.loadFile(CHAIR)
        (name,) = self.documents() - before
        try:
            doc = FreeCAD.getDocument(name)
            self.assertEqual(doc.Label, "chair")
            self.assertEqual(feature_counts(doc), expected_counts(program.load(CHAIR)))
        finally:
            FreeCAD.closeDocument(name)

    def test_load_file_into_a_document_imports_there(self):
        FreeCAD.loadFile(CHAIR, self.doc.Name)
        self.assertEqual(feature_counts(self.doc), expected_counts(program.load(CHAIR)))

    def test_a_fem_mesh_json_still_opens_as_a_fem_mesh(self):
        import Fem
        from feminout import importYamlJsonMesh

        mesh = Fem.FemMesh()
        for k, p in enumerate(((0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)), 1):
            mesh.addNode(*p, k)
        mesh.addVolume([1, 2, 3, 4], 1)
        path = os.path.join(self.tmp, "tetra.json")
        importYamlJsonMesh.write(path, mesh)
        FreeCAD.loadFile(path, self.doc.Name)
        self.assertEqual([o.TypeId for o in self.doc.Objects], ["Fem::FemMeshObject"])
        self.assertEqual(self.doc.Objects[0].FemMesh.NodeCount, 4)

    def test_freecadcmd_opens_a_program_named_on_its_command_line(self):
        report = os.path.join(self.tmp, "documents.json")
        check = os.path.join(self.tmp, "check.py")
        with open(check, "w", encoding="utf-8") as f:
            f.write("import FreeCAD, json, os\n"
                    "docs = [FreeCAD.getDocument(n) for n in FreeCAD.listDocuments()]\n"
                    "json.dump([[d.Label, [o.TypeId for o in d.Objects]] for d in docs], open(%r, 'w'))\n"
                    "os._exit(0)\n" % report)
        child = subprocess.run([sys.executable, CHAIR, check], capture_output=True, text=True, timeout=300)
        self.assertTrue(os.path.exists(report), child.stdout[-2000:] + child.stderr[-2000:])
        with open(report, encoding="utf-8") as f:
            (label, types), = json.load(f)
        self.assertEqual(label, "chair")
        self.assertEqual(types.count("PartDesign::Pad"), expected_counts(program.load(CHAIR))[0])
        self.assertNotIn("Traceback", child.stdout + child.stderr)


class BatchTest(unittest.TestCase):
    def test_a_program_whose_cut_splits_a_part_converts(self):
        tmp = tempfile.mkdtemp(prefix="img2cad-test-")
        try:
            split = write_json(tmp, "split.img2cad.json", split_by_cut())
            result = os.path.join(tmp, "results.jsonl")
            out = os.path.join(tmp, "out")
            self.assertEqual(batch.run([split, "--out", out, "--result", result]), 0)
            with open(result, encoding="utf-8") as f:
                (record,) = [json.loads(line) for line in f]
            self.assertTrue(record["ok"], record)
            self.assertEqual(len(Part.read(os.path.join(out, "split.step")).Solids), 2)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)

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
