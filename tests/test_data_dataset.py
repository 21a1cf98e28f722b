"""`img2cad data generate` and the dataset on disk: manifest integrity, disjoint splits,
resuming, determinism across runs and worker counts, refusals, and the Record reader."""

import json
import os

import pytest

from cli_runner import assert_same_data
from freecad_img2cad import program
from img2cad import cli
from img2cad.data import dataset, sample


def run(*argv):
    args = cli.parser().parse_args(["data", "generate", *argv])
    return args.run(args)


def folders(root):
    return sorted(n for n in os.listdir(root) if os.path.isdir(os.path.join(root, n)))


def snapshot(root):
    """Every file under root with its content, for 'nothing changed' checks."""
    out = {}
    for base, _, names in os.walk(root):
        for name in names:
            with open(os.path.join(base, name), "rb") as f:
                out[os.path.relpath(os.path.join(base, name), root)] = f.read()
    return out


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("chairs"))
    assert run("--category", "chair", "-n", "5", "--out", root, "--seed", "4", "--views", "2", "--size", "64") == 0
    return root


def test_the_manifest_lists_every_sample_once_with_disjoint_splits(made):
    manifest = json.load(open(os.path.join(made, "manifest.json")))
    ids = [s["id"] for s in manifest["samples"]]
    assert ids == [dataset.sample_id("chair", 4, i) for i in range(5)] == folders(made)
    splits = manifest["splits"]
    assert sorted(sum(splits.values(), [])) == sorted(ids)
    assert not set(splits["train"]) & set(splits["val"]) and not set(splits["train"]) & set(splits["test"])
    assert not set(splits["val"]) & set(splits["test"])
    for s in manifest["samples"]:
        assert s["split"] == dataset.split_of(s["id"])
        on_disk = json.load(open(os.path.join(made, s["id"], "sample.json")))
        assert dict(on_disk, split=s["split"]) == s
        for view in s["views"]:
            for key in ("image", "mask", "camera"):
                assert os.path.isfile(os.path.join(made, s["id"], view[key]))
    assert manifest["statistics"] == dataset.statistics("chair", manifest["samples"])
    assert json.load(open(os.path.join(made, "statistics.json"))) == manifest["statistics"]
    stats = manifest["statistics"]
    assert stats["samples"] == 5 and sum(stats["splits"].values()) == 5
    assert sum(stats["symmetry"].values()) == 5
    assert stats["labels"]["seat"]["objects"] == sum("seat" in s["labels"] for s in manifest["samples"])
    assert 0 < os.path.getsize(os.path.join(made, "contact_sheet.jpg")) < 1_000_000
    assert not [n for n in os.listdir(made) if n.startswith(".")]  # no lock, no temp folders


def test_splits_are_fixed_by_the_id_and_near_80_10_10():
    ids = [dataset.sample_id("table", 0, i) for i in range(3000)]
    assert [dataset.split_of(i) for i in ids] == [dataset.split_of(i) for i in ids]
    shares = {name: sum(dataset.split_of(i) == name for i in ids) / len(ids) for name, _ in dataset.SPLITS}
    assert shares["train"] == pytest.approx(0.8, abs=0.03) and shares["test"] == pytest.approx(0.1, abs=0.02)


def test_records_read_every_kind_of_ground_truth(made):
    records = dataset.records(made)
    assert len(records) == 5
    assert [r.id for r in dataset.records(made, "test")] == [r.id for r in records if r.split == "test"]
    r = records[0]
    prog = r.program()
    assert prog.category == "chair" and r.structure().startswith("@category chair")
    mesh, face_parts = r.mesh()
    assert len(face_parts) == len(mesh.faces) and face_parts.max() < len(prog.parts)
    points = r.points()
    assert points["points"].shape == (sample.POINTS, 3)
    assert set(points["vocabulary"]) == set(program.VOCABULARY["chair"])
    assert r.image(1).shape == (64, 64, 3) and r.mask(1).dtype == bool and r.camera(1)["view"] == "arbitrary"
    with pytest.raises(dataset.DatasetError, match="unknown split 'dev'"):
        dataset.records(made, "dev")


def test_a_rerun_keeps_what_exists_and_remakes_only_what_is_missing(made, capsys):
    before = snapshot(made)
    assert run("--category", "chair", "-n", "5", "--out", made, "--seed", "4", "--views", "2", "--size", "64") == 0
    assert "(0 made now)" in capsys.readouterr().out
    assert snapshot(made) == before
    victim = dataset.sample_id("chair", 4, 2)
    for name in os.listdir(os.path.join(made, victim)):
        os.unlink(os.path.join(made, victim, name))
    os.rmdir(os.path.join(made, victim))
    os.mkdir(os.path.join(made, sample.TEMP_PREFIX + "left-by-a-crash"))
    assert run("--category", "chair", "-n", "5", "--out", made, "--seed", "4", "--views", "2", "--size", "64") == 0
    assert "(1 made now)" in capsys.readouterr().out
    after = snapshot(made)
    same = [k for k in before if k.startswith(victim) and k.endswith((".json", ".txt", ".npz", ".png"))]
    assert same and all(after[k] == before[k] for k in same)  # the remade sample is the same sample
    assert sample.TEMP_PREFIX + "left-by-a-crash" not in os.listdir(made)


def test_other_settings_or_a_changed_generator_are_refused(made, capsys, monkeypatch):
    before = snapshot(made)
    assert run("--category", "chair", "-n", "5", "--out", made, "--seed", "4", "--views", "1", "--size", "64") == 1
    err = capsys.readouterr().err
    assert "dataset.json" in err and "views=2, not 1" in err
    monkeypatch.setattr(sample, "GENERATOR_VERSION", sample.GENERATOR_VERSION + 1)
    assert run("--category", "chair", "-n", "5", "--out", made, "--seed", "4", "--views", "2", "--size", "64") == 1
    assert "generator=%d, not %d" % (sample.GENERATOR_VERSION - 1, sample.GENERATOR_VERSION) in capsys.readouterr().err
    assert snapshot(made) == before


@pytest.mark.parametrize("argv,message", [(("-n", "0"), "-n must be at least 1"), (("--size", "10"), "--size must be"),
                                          (("--workers", "0"), "--workers must be")])
def test_bad_arguments_are_refused(tmp_path, capsys, argv, message):
    assert run("--category", "table", "-n", "2", "--out", str(tmp_path / "x"), *argv) == 2
    assert message in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "x")


def test_a_live_lock_refuses_a_second_generator_and_a_stale_one_is_cleared(tmp_path, capsys):
    root = tmp_path / "locked"
    root.mkdir()
    (root / ".generate.lock").write_text("%d\n" % os.getpid())
    assert run("--category", "table", "-n", "1", "--out", str(root), "--views", "0") == 1
    assert "another generator (pid %d)" % os.getpid() in capsys.readouterr().err
    (root / ".generate.lock").write_text("999999999\n")
    assert run("--category", "table", "-n", "1", "--out", str(root), "--views", "0") == 0


def test_a_sample_that_cannot_be_made_fails_the_run_without_a_manifest(tmp_path, monkeypatch, capsys):
    real = sample.generate

    def flaky(category, seed, **kw):
        if kw["sample_id"].endswith("000001"):
            raise sample.GenerationError("made to fail")
        return real(category, seed, **kw)

    monkeypatch.setattr(sample, "generate", flaky)
    root = tmp_path / "partial"
    assert run("--category", "storagefurniture", "-n", "2", "--out", str(root), "--views", "0") == 1
    err = capsys.readouterr().err
    assert "storagefurniture-s0-000001: made to fail" in err and "1 of 2 samples failed" in err
    assert folders(root) == ["storagefurniture-s0-000000"] and not (root / "manifest.json").exists()


def test_workers_give_the_same_dataset_as_one_process(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    assert run("--category", "table", "-n", "3", "--out", str(one), "--views", "0", "--seed", "11") == 0
    assert run("--category", "table", "-n", "3", "--out", str(two), "--views", "0", "--seed", "11", "--workers", "2") == 0
    assert_same_data(str(one), str(two), snapshot(one), snapshot(two))
