"""The whole predict path with the shipped models: a photo through the server to validated,
built, scaled candidates, and `img2cad predict` writing its three files per image.
Needs the shipped weights of stage 1 and the chair assembler (skipped, saying so, without)."""

import base64
import io
import os
import subprocess
import sys
import threading

import pytest
from PIL import Image

from freecad_img2cad import client, program
from img2cad.server import dimensions, kernel_worker, pipeline, protocol, service

from conftest import EXAMPLES, REPO

WEIGHTS = os.path.join(REPO, "inference", "img2cad", "weights")
NEEDED = [os.path.join(WEIGHTS, n) for n in ("structure-builtin.safetensors", "assembler-chair.safetensors")]
PHOTO = os.path.join(EXAMPLES, "images", "chair.jpg")

pytestmark = pytest.mark.skipif(not all(map(os.path.exists, NEEDED)),
                                reason="no shipped weights (%s)" % ", ".join(NEEDED))


@pytest.fixture(scope="module")
def server_address():
    kernel = kernel_worker.KernelWorker()
    models = pipeline.Models()
    work = pipeline.Pipeline(models, kernel)
    server = service.Server("tok", work.methods(), models.describe, time_limit=300)
    address = server.listen_tcp()
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield address
    server.shutdown()
    kernel.stop()


def test_predict_returns_built_candidates_at_the_known_size(server_address):
    stages = []
    with client.Client(server_address, "tok", timeout=300) as c:
        reply = c.call("predict", {"image": PHOTO, "category": "chair", "candidates": 2, "steps": 8,
                                   "known_dimension": "seat height 450 mm",
                                   "formats": ["stl", "step", "thumbnail", "overlay"]},
                       progress=lambda p: stages.append(p["stage"]), timeout=300)
    assert {"queued", "decode", "preprocess", "structure", "assemble", "build"} <= set(stages)
    assert 1 <= len(reply["candidates"]) <= 2
    for candidate in reply["candidates"]:
        prog = program.from_dict(candidate["program"])
        assert prog.category == "chair" and candidate["solids"] >= 1 and candidate["volume"] > 0
        seat = dimensions.parse("seat height 450 mm")
        assert dimensions.measure(prog, seat) == pytest.approx(450.0, rel=1e-6)
        assert candidate["step"].startswith("ISO-10303-21")
        stl = base64.b64decode(candidate["stl"])
        assert len(stl) == 84 + 50 * int.from_bytes(stl[80:84], "little")
        overlay = Image.open(io.BytesIO(base64.b64decode(candidate["overlay"])))
        assert overlay.size == (1024, 512)  # the photo crop, and the model drawn over it
        assert Image.open(io.BytesIO(base64.b64decode(candidate["thumbnail"]))).format == "PNG"
    scores = [c["score"] for c in reply["candidates"]]
    assert scores == sorted(scores, reverse=True)


def test_unguided_temperature_zero_gives_the_same_program_for_every_seed_and_a_bad_one_is_named(server_address):
    with client.Client(server_address, "tok", timeout=300) as c:
        params = {"image": PHOTO, "category": "chair", "steps": 8, "guidance": False, "temperature": 0, "formats": []}
        first, second = (c.call("predict", dict(params, seed=seed), timeout=300) for seed in (1, 2))
        assert first["candidates"][0]["program"] == second["candidates"][0]["program"]
        with pytest.raises(client.ServerError) as e:
            c.call("predict", dict(params, temperature=-1))
        assert e.value.code == protocol.INVALID_PARAMS and "params.temperature" in e.value.message


def test_predict_command_writes_program_mesh_and_step(tmp_path, server_address):
    token = tmp_path / "token"
    token.write_text("tok")
    done = subprocess.run([sys.executable, "-m", "img2cad.cli", "predict", PHOTO, "--category", "chair", "--steps", "8",
                           "--out", str(tmp_path / "out"), "--server", server_address, "--token-file", str(token)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    out = tmp_path / "out"
    assert sorted(os.listdir(out)) == ["chair.img2cad.json", "chair.step", "chair.stl", "summary.json"]
    assert program.load(str(out / "chair.img2cad.json")).category == "chair"
