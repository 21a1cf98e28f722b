"""The Assembler interface and its weight files: validated programs in the object frame with
uncertainty and a weights id, failed samples dropped, and clear errors for missing,
foreign or mismatched weights."""

import json
import os

import numpy as np
import pytest
import torch

from freecad_img2cad import program, structure
from img2cad import kernel
from img2cad.stage2 import assembler, encoding, weights
from img2cad.stage2.assembler import load_assembler
from img2cad.stage2.model import ModelConfig, TrAssembler

torch.set_num_threads(1)
VOCAB = program.VOCABULARY["table"]
IMAGE = np.full((100, 80, 3), 200, dtype=np.uint8)


def _round_table():
    """One disc top, z 700..730, off-centre: the assembler must move it to the object frame."""
    loop = program.Loop(None, (program.Circle((0.0, 0.0), 400.0),))
    ext = program.Extrusion(program.Plane((50.0, -20.0, 700.0)), program.Profile(loop), program.Extent("one_sided", 30.0))
    return program.Program("table", (program.Part("top", 0, (ext,)),), program.Symmetry("reflection", (0, 0, 0), (1, 0, 0)))


def _save(tmp_path, variant, prog, zero_head):
    torch.manual_seed(0)
    cfg = ModelConfig("table", variant, width=16, heads=2, row_depth=1, global_depth=1, ffn=16, components=2,
                      vocabulary=VOCAB)
    model = TrAssembler(cfg)
    if zero_head:  # the regression head then predicts exactly the standardisation mean
        torch.nn.init.zeros_(model.head[-1].weight)
        torch.nn.init.zeros_(model.head[-1].bias)
    t = encoding.template(structure.structure_of(prog))
    st = encoding.Standardiser.fit([(t, encoding.encode(prog))])
    tmp_path.mkdir(parents=True, exist_ok=True)
    stem = str(tmp_path / ("assembler-" + variant))
    assert weights.save(stem, model, st, 0.5, {"training": {"command": "test"}}) == load_assembler(stem).meta["id"]
    return stem


def test_sample_returns_validated_programs_in_the_object_frame(tmp_path):
    prog = _round_table()
    stem = _save(tmp_path, "regression", prog, zero_head=True)
    a = load_assembler(stem, "table")
    out = a.sample(IMAGE, structure.structure_of(prog), n=3, steps=4, guidance=False, seed=1)
    assert len(out) == 3
    p = out[0]
    program.validate(p)
    lo, hi = program.bounding_box(p)
    assert lo[2] == pytest.approx(0.0, abs=1e-6) and hi[2] == pytest.approx(30.0, abs=1e-4)
    assert (lo[0] + hi[0]) / 2 == pytest.approx(0.0, abs=1e-3) and (lo[1] + hi[1]) / 2 == pytest.approx(0.0, abs=1e-3)
    assert p.parts[0].extrusions[0].profile.outer.curves[0].radius == pytest.approx(400.0, abs=1e-3)
    assert p.metadata["models"]["assembler"].startswith("assembler-regression@")
    assert p.metadata["uncertainty"]["parts[0].extrusions[0].profile.outer.curves[0].radius"] == 0.0
    assert p.symmetry.type == "reflection"
    program.loads(program.dumps(p))  # the metadata survives the file format
    assert kernel.build(p).n_solids == 1
    guided = a.sample(IMAGE, structure.structure_of(prog), n=1, steps=4, guidance=True, seed=1)
    assert len(guided) == 1 and a.last_report["guided_steps"] == 1


def test_samples_that_do_not_validate_are_dropped_and_reported(tmp_path, caplog):
    """A rectangle whose four line ends all come out as the mean end point has zero-length sides."""
    square = program.Loop((0.0, 0.0), tuple(program.Line(e) for e in ((500.0, 0.0), (500.0, 300.0), (0.0, 300.0), (0.0, 0.0))))
    ext = program.Extrusion(program.Plane((0.0, 0.0, 700.0)), program.Profile(square), program.Extent("one_sided", 30.0))
    prog = program.Program("table", (program.Part("top", 0, (ext,)),))
    stem = _save(tmp_path, "regression", prog, zero_head=True)
    a = load_assembler(stem, "table")
    assert a.sample(IMAGE, structure.structure_of(prog), n=2, steps=2, guidance=False) == []
    assert len(a.last_report["dropped"]) == 2 and "zero-length line" in a.last_report["dropped"][0]
    assert "2 of 2 samples dropped" in caplog.text


def test_flow_weights_round_trip_and_sample_deterministically(tmp_path):
    prog = _round_table()
    stem = _save(tmp_path, "full", prog, zero_head=False)
    a, b = load_assembler(stem), load_assembler(stem + ".safetensors", "table")
    s = structure.structure_of(prog)
    pa = a.sample(IMAGE, s, n=2, steps=3, guidance=False, seed=4)
    pb = b.sample(IMAGE, s, n=2, steps=3, guidance=False, seed=4)
    assert [program.dumps(p) for p in pa] == [program.dumps(p) for p in pb]


def test_the_weights_id_changes_with_the_tensors_not_only_the_config(tmp_path):
    """Retraining with an unchanged config must give a new id, or reports cannot tell the runs apart."""
    prog = _round_table()
    first = _save(tmp_path / "a", "full", prog, zero_head=False)
    retrained = _save(tmp_path / "b", "full", prog, zero_head=True)
    meta_first, meta_retrained = (json.loads(open(s + ".json").read()) for s in (first, retrained))
    assert meta_first["config_hash"] == meta_retrained["config_hash"]
    id_first, id_retrained = load_assembler(first).meta["id"], load_assembler(retrained).meta["id"]
    assert id_first.startswith("assembler-full@") and id_first != id_retrained
    assert load_assembler(first).meta["id"] == id_first


def test_missing_foreign_and_mismatched_weights_are_clear_errors(tmp_path):
    with pytest.raises(weights.WeightsError, match="assembler weights not found"):
        load_assembler(str(tmp_path / "nothing"), "table")
    stem = _save(tmp_path, "full", _round_table(), zero_head=False)
    with pytest.raises(weights.WeightsError, match="for category table, not chair"):
        load_assembler(stem, "chair")
    meta = json.loads(open(stem + ".json").read())
    meta["model"]["width"] = 32
    open(stem + ".json", "w").write(json.dumps(meta))
    with pytest.raises(weights.WeightsError, match="config hash"):
        load_assembler(stem, "table")
    meta["config_hash"] = weights.config_hash(meta["model"], meta["standardiser"], meta["shift"])
    open(stem + ".json", "w").write(json.dumps(meta))
    with pytest.raises(weights.WeightsError, match="tensors belong to config"):
        load_assembler(stem, "table")
    with pytest.raises(ValueError, match="needs a weights path or a category"):
        load_assembler()


def test_the_shipped_default_weights_load_when_present():
    stem = weights.default_stem("chair")
    if not os.path.exists(stem + ".json"):
        pytest.skip("no shipped chair weights in this checkout")
    a = load_assembler(category="chair")
    assert a.category == "chair" and a.meta["training"]["data_seed"] is not None


def test_weights_trained_with_another_label_order_are_refused_naming_file_and_labels(tmp_path, monkeypatch):
    stem = _save(tmp_path, "full", _round_table(), zero_head=False)
    swapped = list(VOCAB)
    swapped[0], swapped[1] = swapped[1], swapped[0]  # top <-> leg: every top would be encoded as a leg
    monkeypatch.setitem(program.VOCABULARY, "table", tuple(swapped))
    with pytest.raises(weights.WeightsError) as err:
        load_assembler(stem, "table")
    message = str(err.value)
    assert message.startswith(stem + ".json: the table labels the weights were trained with differ")
    assert "label 0 is 'top' in the file, 'leg' here; label 1 is 'leg' in the file, 'top' here" in message


def test_weights_that_record_no_vocabulary_are_refused(tmp_path):
    stem = _save(tmp_path, "full", _round_table(), zero_head=False)
    meta = json.loads(open(stem + ".json").read())
    meta["model"]["vocabulary"] = []
    meta["config_hash"] = weights.config_hash(meta["model"], meta["standardiser"], meta["shift"])
    open(stem + ".json", "w").write(json.dumps(meta))
    with pytest.raises(weights.WeightsError, match="the file records no label vocabulary"):
        load_assembler(stem, "table")


def test_every_shipped_assembler_records_the_codes_vocabulary():
    shipped = sorted(f for f in os.listdir(weights.WEIGHTS_DIR) if f.startswith("assembler-") and f.endswith(".json"))
    ablations = os.path.join(weights.WEIGHTS_DIR, "ablations")
    shipped += [os.path.join("ablations", f) for f in sorted(os.listdir(ablations)) if f.endswith(".json")] \
        if os.path.isdir(ablations) else []
    if not shipped:
        pytest.skip("no shipped assembler weights in this checkout")
    for name in shipped:
        meta = json.loads(open(os.path.join(weights.WEIGHTS_DIR, name)).read())
        assert meta["model"]["vocabulary"] == list(program.VOCABULARY[meta["model"]["category"]]), name


def test_a_folder_of_per_category_weights_serves_each_category(tmp_path):
    from img2cad.server import pipeline

    folder = tmp_path / "weights"
    _save(folder, "full", _round_table(), zero_head=False)
    os.rename(folder / "assembler-full.json", folder / "assembler-table.json")
    os.rename(folder / "assembler-full.safetensors", folder / "assembler-table.safetensors")
    assert load_assembler(str(folder), "table").category == "table"
    assert pipeline.assembler_loader(str(folder))("table").category == "table"  # what --assembler-model DIR gives
    with pytest.raises(weights.WeightsError) as err:
        load_assembler(str(folder), "chair")
    assert str(err.value) == ("%s: the folder has no chair weights (assembler-chair.json and .safetensors); "
                              "it has weights for: table" % (folder / "assembler-chair.json"))


def test_one_weights_file_for_another_category_says_how_to_serve_every_category(tmp_path):
    stem = _save(tmp_path, "full", _round_table(), zero_head=False)
    with pytest.raises(weights.WeightsError, match="for category table, not chair .*give a folder of per-category"):
        load_assembler(stem + ".safetensors", "chair")


def _sampler_drawing(monkeypatch, a, prog, offsets=None):
    """Make the assembler's sampler return `prog` itself (standardised) for every draw, draw k
    moved by offsets[k] at the given {(part, row, column): [per draw]} entries."""
    t = encoding.template(structure.structure_of(prog))
    exact = torch.from_numpy(a.standardiser.forward(t, encoding.encode(prog)))

    def drawn(model, batch, **kw):
        x = exact.expand(batch.mask.shape).clone()
        for entry, per_draw in (offsets or {}).items():
            for k, offset in enumerate(per_draw):
                x[(k,) + entry] += offset
        return x

    monkeypatch.setattr(assembler.flow, "sample", drawn)


def test_programs_come_most_typical_first(tmp_path, monkeypatch):
    """Five draws of the disc radius: four agree, one is far off. The consensus draw comes
    first, the outlier last, whatever order the sampler produced them in."""
    prog = _round_table()
    a = load_assembler(_save(tmp_path, "regression", prog, zero_head=True), "table")
    s = structure.structure_of(prog)
    radius = next(k for k, path in encoding.attribute_paths(s).items() if path.endswith("radius"))
    std = a.standardiser.std[encoding.template(s).commands[radius[:2]], radius[2]]
    _sampler_drawing(monkeypatch, a, prog, {radius: [30.0 / std, 2.0 / std, 0.0, -1.0 / std, -3.0 / std]})
    out = a.sample(IMAGE, s, n=5, steps=2, guidance=False)
    radii = [p.parts[0].extrusions[0].profile.outer.curves[0].radius for p in out]
    assert radii == pytest.approx([400.0, 399.0, 402.0, 397.0, 430.0], abs=1e-3)
    assert assembler.typical_first([np.zeros(2), np.ones(2)], np.ones(2, bool)) == [0, 1]  # a tie keeps the order
    assert assembler.typical_first([np.ones(2)], np.ones(2, bool)) == [0]


def test_build_false_validates_but_leaves_the_build_to_the_caller(tmp_path, monkeypatch):
    """A cut that removes its whole part is a valid program but cannot be built: dropped by
    the in-process build, returned (in the object frame) when the caller builds it itself."""
    def square(half):
        corners = ((half, -half), (half, half), (-half, half), (-half, -half))
        return program.Profile(program.Loop((-half, -half), tuple(program.Line(c) for c in corners)))

    plane = program.Plane((10.0, 0.0, 100.0))
    top = program.Extrusion(plane, square(50.0), program.Extent("one_sided", 20.0))
    cut = program.Extrusion(plane, square(80.0), program.Extent("symmetric", 50.0), "cut")
    prog = program.Program("table", (program.Part("top", 0, (top, cut)),))
    a = load_assembler(_save(tmp_path, "regression", prog, zero_head=True), "table")
    s = structure.structure_of(prog)
    _sampler_drawing(monkeypatch, a, prog)
    assert a.sample(IMAGE, s, n=1, steps=2, guidance=False) == []
    assert "cut" in a.last_report["dropped"][0]
    out = a.sample(IMAGE, s, n=1, steps=2, guidance=False, build=False)
    assert len(out) == 1 and program.bounding_box(out[0])[0] == pytest.approx((-50.0, -50.0, 0.0), abs=1e-6)
    with pytest.raises(kernel.KernelError):
        kernel.build(out[0])


def test_on_step_sees_every_step_and_can_stop_the_sampling(tmp_path):
    stem = _save(tmp_path, "full", _round_table(), zero_head=False)
    a = load_assembler(stem, "table")
    s = structure.structure_of(_round_table())
    seen = []
    a.sample(IMAGE, s, n=2, steps=3, guidance=False, on_step=lambda i, steps: seen.append((i, steps)))
    assert seen == [(0, 3), (1, 3), (2, 3)]

    class Stop(Exception):
        pass

    def stop(i, steps):
        seen.append(i)
        if i == 1:
            raise Stop()

    seen.clear()
    with pytest.raises(Stop):
        a.sample(IMAGE, s, n=1, steps=5, guidance=False, on_step=stop)
    assert seen == [0, 1]
