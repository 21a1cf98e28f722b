"""`img2cad serve` as a user starts it: first stdout line, private token file, discovery
record, health and build over the socket, clean shutdown; and the known-dimension rules."""

import json
import os
import shutil
import subprocess
import sys
import zipfile

import pytest

from freecad_img2cad import client, program
from img2cad.server import dimensions

from conftest import EXAMPLES

CHAIR = os.path.join(EXAMPLES, "chair.img2cad.json")


def start_server(tmp_path, *options):
    env = dict(os.environ, IMG2CAD_RUNTIME_DIR=str(tmp_path / "run"))
    process = subprocess.Popen([sys.executable, "-m", "img2cad.cli", "serve", "--port", "0", "--lazy", *options],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    first = json.loads(process.stdout.readline())
    return process, first, env


def test_serve_prints_its_address_then_answers_and_shuts_down(tmp_path):
    process, first, _ = start_server(tmp_path)
    try:
        assert set(first) == {"address", "token_file"} and first["address"].startswith("127.0.0.1:")
        assert os.stat(first["token_file"]).st_mode & 0o777 == 0o600
        record = json.loads((tmp_path / "run" / client.SERVER_FILE).read_text())
        assert record["address"] == first["address"] and record["pid"] == process.pid
        with client.Client.from_token_file(first["address"], first["token_file"]) as c:
            assert c.call("health")["status"] == "ok"
            built = c.call("build", {"program": program.to_dict(program.load(CHAIR)), "formats": ["step"]}, timeout=120)
            assert built["solids"] == 1 and built["step"].startswith("ISO-10303-21")
            assert c.call("shutdown") == {"stopping": True}
        assert process.wait(timeout=30) == 0
        assert not os.path.exists(first["token_file"])  # the token dies with the server
        assert not (tmp_path / "run" / client.SERVER_FILE).exists()
    finally:
        process.kill()
        process.wait()


def test_serve_refuses_a_public_address_unless_asked_and_zero_threads(tmp_path):
    env = dict(os.environ, IMG2CAD_RUNTIME_DIR=str(tmp_path))
    done = subprocess.run([sys.executable, "-m", "img2cad.cli", "serve", "--host", "0.0.0.0"], env=env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "--allow-remote" in done.stderr and done.stdout == ""
    done = subprocess.run([sys.executable, "-m", "img2cad.cli", "serve", "--threads", "0"], env=env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "--threads must be at least 1" in done.stderr and done.stdout == ""


def test_known_dimensions_scale_the_program():
    chair = program.load(CHAIR)
    seat = dimensions.parse("seat height 450 mm")
    assert (seat.label, seat.axis, seat.mm) == ("seat", "height", 450.0)
    scaled, factor = dimensions.apply(chair, seat)
    assert dimensions.measure(scaled, seat) == pytest.approx(450.0)
    low, high = program.bounding_box(chair), program.bounding_box(scaled)
    assert high[1][2] == pytest.approx(low[1][2] * factor)  # uniform: the overall height follows
    assert dimensions.parse("width 1.2 m").mm == pytest.approx(1200.0)
    assert dimensions.parse("Height: 30 in").mm == pytest.approx(762.0)
    with pytest.raises(dimensions.DimensionError, match="expected e.g."):
        dimensions.parse("about this big")
    with pytest.raises(dimensions.DimensionError, match="no part labelled 'drawer'"):
        dimensions.apply(chair, dimensions.parse("drawer width 400"))


PHOTOS = os.path.join(EXAMPLES, "images")


def run_cli(env, *args):
    return subprocess.run([sys.executable, "-m", "img2cad.cli", *args], env=env, capture_output=True, text=True,
                          timeout=240)


def test_predict_reports_each_bad_input_and_writes_nothing_partial(tmp_path):
    process, first, env = start_server(tmp_path, "--structure-model", str(tmp_path / "absent.safetensors"))
    try:
        out = tmp_path / "out"
        done = run_cli(env, "predict", os.path.join(PHOTOS, "broken.jpg"), os.path.join(PHOTOS, "chair.jpg"),
                       "--out", str(out), "--server", first["address"], "--token-file", first["token_file"])
        assert done.returncode == 1
        errors = [line for line in done.stderr.splitlines() if line.startswith("error: ")]
        assert len(errors) == 2
        assert "broken.jpg: the image data is damaged or truncated" in errors[0]
        assert "chair.jpg" in errors[1] and "absent.safetensors" in errors[1]
        summary = json.loads((out / "summary.json").read_text())
        assert [r["ok"] for r in summary] == [False, False]
        assert sorted(os.listdir(out)) == ["summary.json"]  # no program, mesh or STEP of a failed image
        with client.Client.from_token_file(first["address"], first["token_file"]) as c:
            health = c.call("health")  # a server the CLI did not start keeps running
        assert "absent.safetensors" in health["models"]["structure"]["error"]
    finally:
        process.terminate()
        assert process.wait(timeout=30) == 0


def test_predict_starts_a_server_when_none_runs_and_stops_it(tmp_path):
    env = dict(os.environ, IMG2CAD_RUNTIME_DIR=str(tmp_path / "run"))
    done = run_cli(env, "predict", os.path.join(PHOTOS, "broken.jpg"), "--out", str(tmp_path / "out"))
    assert done.returncode == 1 and "broken.jpg: the image data is damaged" in done.stderr
    assert not (tmp_path / "run" / client.SERVER_FILE).exists()  # the server it started has gone
    assert not [n for n in os.listdir(tmp_path / "run") if n.endswith(".token")]


def test_convert_writes_a_report_skips_finished_images_and_fails_on_any_error(tmp_path):
    process, first, env = start_server(tmp_path, "--structure-model", str(tmp_path / "absent.safetensors"))
    try:
        out = tmp_path / "out"
        out.mkdir()
        # converted by an earlier run: a real program, an FCStd archive with its Document.xml, a STEP
        shutil.copy(os.path.join(EXAMPLES, "pedestal_table.img2cad.json"), out / "table.img2cad.json")
        with zipfile.ZipFile(out / "table.FCStd", "w") as archive:
            archive.writestr("Document.xml", "<Document/>")
        (out / "table.step").write_text("ISO-10303-21;\n")
        done = run_cli(env, "convert", *(os.path.join(PHOTOS, n) for n in ("broken.jpg", "chair.jpg", "table.jpg")),
                       "--out", str(out), "--server", first["address"], "--token-file", first["token_file"])
        assert done.returncode == 1
        import csv
        with open(out / "report.csv", newline="") as f:
            rows = {os.path.basename(r["image"]): r for r in csv.DictReader(f)}
        assert rows["broken.jpg"]["status"] == "failed" and "truncated" in rows["broken.jpg"]["error"]
        assert rows["chair.jpg"]["status"] == "failed" and "absent.safetensors" in rows["chair.jpg"]["error"]
        assert rows["table.jpg"]["status"] == "skipped (done earlier)"
        assert sorted(os.listdir(out)) == ["report.csv", "table.FCStd", "table.img2cad.json", "table.step"]
    finally:
        process.terminate()
        process.wait(timeout=30)


def test_model_folders_given_to_serve_reach_both_stages(tmp_path):
    from img2cad import pipeline as core
    from img2cad.server import pipeline

    models = pipeline.Models(pipeline.predictor_loader(str(tmp_path / "s1.safetensors")),
                             pipeline.assembler_loader(str(tmp_path / "s2")))
    for load, name in ((models.predictor, "s1.safetensors"), (lambda: models.assembler("chair"), "s2")):
        with pytest.raises(core.ModelUnavailable) as e:
            load()
        assert str(tmp_path / name) in str(e.value)  # the server answers it as a bad-input error
    described = models.describe()
    assert "s1.safetensors" in described["structure"]["error"] and "s2" in described["assembler:chair"]["error"]
