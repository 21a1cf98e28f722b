"""The inference server over a real loopback socket: protocol errors, authentication, size
limit, disconnects, 20 concurrent clients, cancel, busy queue, time limits, builds."""

import base64
import io
import json
import os
import socket
import threading
import time

import numpy as np
import torch
import pytest
from PIL import Image

from freecad_img2cad import client, program, structure
from img2cad.server import auth, kernel_worker, pipeline, protocol, service
from img2cad.stage1.predictor import StructurePrediction
from img2cad.stage2 import encoding
from img2cad.stage2.assembler import Assembler
from img2cad.stage2.model import ModelConfig, TrAssembler

TOKEN = "t0ken-for-tests"


def box_program(width, depth=300.0, height=40.0):
    """One rectangular seat, `width` x `depth` x `height` mm."""
    w, d = width / 2, depth / 2
    return {"format": "img2cad-program", "version": 1, "category": "table", "units": "mm", "parts": [{
        "label": "top", "instance": 0, "extrusions": [{
            "plane": {"origin": [0, 0, 0], "rotation": [0, 0, 0]},
            "profile": {"outer": {"start": [-w, -d], "curves": [
                {"type": "line", "end": [w, -d]}, {"type": "line", "end": [w, d]},
                {"type": "line", "end": [-w, d]}, {"type": "line", "end": [-w, -d]}]}},
            "extent": {"type": "one_sided", "distance": height}, "operation": "new"}]}]}


def photo_bytes():
    """A small PNG: a brown block on a light backdrop."""
    image = np.full((120, 160, 3), 235, np.uint8)
    image[30:100, 50:110] = (120, 70, 30)
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG")
    return buffer.getvalue()


class Gate:
    """A structure stage that waits until the test opens the gate, so a request is
    reliably in flight while the test cancels it or disconnects."""

    def __init__(self):
        self.entered, self.opened = threading.Event(), threading.Event()
        self.calls = 0

    def predict(self, image, category="auto", n=1):
        self.calls += 1
        self.entered.set()
        self.opened.wait(20)
        return []


class Untouchable:
    def sample(self, *args, **kwargs):
        raise AssertionError("stage 2 must not run for a cancelled request")


@pytest.fixture(scope="module")
def kernel():
    worker = kernel_worker.KernelWorker()
    worker.start()
    yield worker
    worker.stop()


@pytest.fixture
def gate():
    g = Gate()
    yield g
    g.opened.set()


def start(kernel, gate, **options):
    models = pipeline.Models(lambda: gate, lambda category: Untouchable())
    work = pipeline.Pipeline(models, kernel)
    server = service.Server(TOKEN, work.methods(), models.describe, **options)
    address = server.listen_tcp("127.0.0.1", 0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, address


@pytest.fixture
def running(kernel, gate):
    server, address = start(kernel, gate, queue_size=32)
    yield server, address
    server.shutdown()


def raw(address, *lines):
    """Send raw lines on a fresh connection; return the reply lines (decoded) until one per line."""
    host, port = address.split(":")
    with socket.create_connection((host, int(port)), timeout=10) as sock:
        for line in lines:
            sock.sendall(line + b"\n")
        reader = sock.makefile("rb")
        return [json.loads(reader.readline()) for _ in lines]


def request(method, params=None, token=TOKEN, rid=1):
    message = {"jsonrpc": "2.0", "id": rid, "method": method, "params": params or {}}
    if token is not None:
        message["token"] = token
    return json.dumps(message).encode()


def test_health_reports_the_server(running):
    server, address = running
    with client.Client(address, TOKEN) as c:
        health = c.call("health")
    assert health["status"] == "ok" and health["address"] == address
    assert {"health", "predict", "build", "cancel"} <= set(health["methods"])
    assert health["models"]["structure"]["loaded"] is False


def test_malformed_lines_get_errors_and_the_connection_stays_usable(running):
    _, address = running
    replies = raw(address, b"{not json", b"[1, 2]", b'{"jsonrpc": "2.0", "id": 7}', b"\xff\xfe",
                  b'{"jsonrpc": "2.0", "id": 8, "method": "health", "params": [1], "token": "x"}',
                  request("health", rid=9))
    codes = [r["error"]["code"] for r in replies[:5]]
    assert codes == [protocol.PARSE_ERROR, protocol.INVALID_REQUEST, protocol.INVALID_REQUEST,
                     protocol.PARSE_ERROR, protocol.INVALID_REQUEST]
    assert replies[2]["id"] == 7 and "method" in replies[2]["error"]["message"]
    assert replies[5]["id"] == 9 and replies[5]["result"]["status"] == "ok"


def test_missing_or_wrong_token_is_refused(running):
    _, address = running
    missing, wrong, unknown = raw(address, request("health", token=None), request("health", token="guess"),
                                  request("format_disk", rid=3))
    assert missing["error"] == {"code": protocol.UNAUTHORIZED, "message": "missing token"}
    assert wrong["error"] == {"code": protocol.UNAUTHORIZED, "message": "wrong token"}
    assert unknown["error"]["code"] == protocol.METHOD_NOT_FOUND and "format_disk" in unknown["error"]["message"]
    with pytest.raises(client.ServerError) as e:
        client.Client(running[1], "guess").call("build", {"program": box_program(500)})
    assert e.value.code == protocol.UNAUTHORIZED


def test_oversized_message_closes_only_that_connection(kernel, gate):
    server, address = start(kernel, gate, limits=service.Limits(request_bytes=4096))
    try:
        host, port = address.split(":")
        with socket.create_connection((host, int(port)), timeout=10) as sock:
            sock.sendall(request("health") + b"\n")  # authenticated: the full limit applies
            sock.sendall(b'{"jsonrpc": "2.0", "id": 2, "method": "health", "token": "' + b"x" * 10000)
            reader = sock.makefile("rb")
            assert json.loads(reader.readline())["result"]["status"] == "ok"
            reply = json.loads(reader.readline())
            assert reply["error"]["code"] == protocol.INVALID_REQUEST
            assert "larger than 4096 bytes" in reply["error"]["message"]
            assert reader.readline() == b""  # closed
        with client.Client(address, TOKEN) as c:
            assert c.call("health")["status"] == "ok"
    finally:
        server.shutdown()


def test_twenty_concurrent_clients_each_get_their_own_build(running):
    _, address = running
    results, errors = {}, []

    def one(width):
        try:
            with client.Client(address, TOKEN, timeout=60) as c:
                assert c.call("health")["status"] == "ok"
                results[width] = c.call("build", {"program": box_program(width), "formats": []}, timeout=60)
        except Exception as e:  # collected: an assertion in a thread would be lost
            errors.append(repr(e))

    widths = [400.0 + 10 * i for i in range(20)]
    threads = [threading.Thread(target=one, args=(w,)) for w in widths]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert errors == []
    for width in widths:
        assert results[width]["volume"] == pytest.approx(width * 300 * 40, rel=1e-6)
        assert results[width]["solids"] == 1


def test_build_returns_stl_and_step_and_names_bad_fields(running):
    _, address = running
    with client.Client(address, TOKEN, timeout=60) as c:
        built = c.call("build", {"program": box_program(500), "formats": ["stl", "step"]})
        assert built["step"].startswith("ISO-10303-21")
        stl = base64.b64decode(built["stl"])
        assert len(stl) == 84 + 50 * int.from_bytes(stl[80:84], "little") and built["watertight"]
        bad = box_program(500)
        bad["parts"][0]["extrusions"][0]["extent"]["distance"] = -5
        with pytest.raises(client.ServerError) as e:
            c.call("build", {"program": bad})
        assert e.value.code == protocol.BAD_INPUT and "parts[0].extrusions[0].extent.distance" in e.value.message
        with pytest.raises(client.ServerError) as e:
            c.call("build", {"program": box_program(500), "formats": ["exe"]})
        assert e.value.code == protocol.INVALID_PARAMS and "exe" in e.value.message


def predict_in_background(address, params, replies):
    c = client.Client(address, TOKEN, timeout=30)
    progress = []

    def run():
        try:
            replies.append(c.call("predict", params, progress=progress.append, timeout=30))
        except (client.ServerError, client.ConnectionFailed) as e:
            replies.append(e)

    thread = threading.Thread(target=run)
    thread.start()
    return c, thread, progress


def test_cancel_from_a_second_connection(running, gate):
    server, address = running
    replies = []
    params = {"image_base64": base64.b64encode(photo_bytes()).decode(), "name": "desk.png"}
    c, thread, progress = predict_in_background(address, params, replies)
    assert gate.entered.wait(20)
    deadline = time.monotonic() + 20  # the notifications were sent before the stage ran; let them arrive
    while len(progress) < 3 and time.monotonic() < deadline:
        time.sleep(0.01)
    job = progress[0]["job"]
    assert [p["stage"] for p in progress[:3]] == ["queued", "decode", "preprocess"]
    with client.Client(address, TOKEN) as other:
        assert other.call("cancel", {"job": job}) == {"job": job, "cancelled": True}
        assert other.call("cancel", {"job": 10 ** 6})["cancelled"] is False
    gate.opened.set()
    thread.join(30)
    c.close()
    assert isinstance(replies[0], client.ServerError) and replies[0].code == protocol.CANCELLED
    assert server.jobs == {}


def test_client_disconnecting_mid_request_cancels_it(running, gate):
    server, address = running
    replies = []
    c, thread, _ = predict_in_background(address, {"image_base64": base64.b64encode(photo_bytes()).decode()},
                                         replies)
    assert gate.entered.wait(20)
    c.abort()
    thread.join(10)
    assert isinstance(replies[0], client.ConnectionFailed)
    deadline = time.monotonic() + 5
    while server.jobs and time.monotonic() < deadline:
        gate.opened.set()
        time.sleep(0.05)
    assert server.jobs == {}
    with client.Client(address, TOKEN) as again:
        assert again.call("health")["queue"] == {"waiting": 0, "limit": 32, "running": False}


def test_full_queue_answers_busy_and_time_limit_stops_work(kernel, gate):
    server, address = start(kernel, gate, queue_size=1, time_limit=30)
    try:
        params = {"image_base64": base64.b64encode(photo_bytes()).decode(), "time_limit": 0.5}
        replies = []
        first, t1, _ = predict_in_background(address, params, replies)
        assert gate.entered.wait(20)
        second, t2, _ = predict_in_background(address, {"image": "/nonexistent.png"}, replies)
        time.sleep(0.3)  # the second waits in the queue (its only place)
        with client.Client(address, TOKEN) as third:
            with pytest.raises(client.ServerError) as e:
                third.call("build", {"program": box_program(500)})
            assert e.value.code == protocol.BUSY
        time.sleep(0.5)
        gate.opened.set()
        t1.join(30)
        t2.join(30)
        codes = sorted(r.code for r in replies)
        assert codes == sorted([protocol.TIME_LIMIT, protocol.BAD_INPUT])  # over time; a missing file
        assert any("/nonexistent.png" in r.message for r in replies)
        first.close()
        second.close()
    finally:
        server.shutdown()


def test_remote_peers_are_refused_and_the_token_file_is_private(tmp_path, running):
    server, _ = running
    a, b = socket.socketpair()
    server.handle_connection(a, ("192.0.2.7", 40000))  # returns at once without reading
    a.close()
    assert b.recv(10) == b""
    with pytest.raises(ValueError, match="--allow-remote"):
        auth.check_bind_host("0.0.0.0", allow_remote=False)
    token, path = auth.create_token_file("t.token", str(tmp_path))
    assert (tmp_path / "t.token").stat().st_mode & 0o777 == 0o600
    assert client.read_token(path) == token and len(token) == 64


def test_connections_beyond_the_limit_are_told_busy(kernel, gate):
    server, address = start(kernel, gate, limits=service.Limits(connections=2))
    try:
        held = [client.Client(address, TOKEN) for _ in range(2)]
        for c in held:
            assert c.call("health")["status"] == "ok"  # both are being served now
        reply = raw(address, request("health"))[0]
        assert reply["error"]["code"] == protocol.BUSY and "too many open connections" in reply["error"]["message"]
        held.pop().close()
        time.sleep(0.2)
        with client.Client(address, TOKEN) as again:
            assert again.call("health")["status"] == "ok"
        for c in held:
            c.close()
    finally:
        server.shutdown()


def test_unix_socket_is_private_and_serves(kernel, gate, tmp_path):
    models = pipeline.Models(lambda: gate, lambda category: Untouchable())
    server = service.Server(TOKEN, pipeline.Pipeline(models, kernel).methods(), models.describe)
    path = str(tmp_path / "img2cad.sock")
    address = server.listen_unix(path)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        assert address == "unix:" + path and os.stat(path).st_mode & 0o777 == 0o600
        with client.Client(address, TOKEN) as c:
            assert c.call("health")["address"] == address
    finally:
        server.shutdown()
        thread.join(10)
    assert not os.path.exists(path)  # removed when the server stops


def disc_table():
    loop = program.Loop(None, (program.Circle((0.0, 0.0), 400.0),))
    top = program.Extrusion(program.Plane((0.0, 0.0, 700.0)), program.Profile(loop), program.Extent("one_sided", 30.0))
    return program.Program("table", (program.Part("top", 0, (top,)),))


class DiscStructure:
    """Stage 1 that always proposes the structure of a one-disc table."""

    def predict(self, image, category="auto", n=1):
        return [StructurePrediction(structure.structure_of(disc_table()), 0.0, "test")]


def tiny_assembler(category):
    """A real stage 2 with a tiny untrained network: its sampling runs step by step."""
    cfg = ModelConfig("table", "full", width=16, heads=2, row_depth=1, global_depth=1, ffn=16, components=2,
                      vocabulary=program.VOCABULARY["table"])
    prog = disc_table()
    fitted = encoding.Standardiser.fit([(encoding.template(structure.structure_of(prog)), encoding.encode(prog))])
    return Assembler(TrAssembler(cfg), fitted, 0.5, {"id": "tiny"})


def test_cancel_during_stage_2_sampling_stops_it_promptly(kernel):
    models = pipeline.Models(DiscStructure, tiny_assembler)
    server = service.Server(TOKEN, pipeline.Pipeline(models, kernel).methods(), models.describe)
    address = server.listen_tcp("127.0.0.1", 0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    sent = []

    def cancel_once_sampling(params):
        if params["stage"] == "assemble" and "step" in params["message"] and not sent:
            with client.Client(address, TOKEN) as other:
                assert other.call("cancel", {"job": params["job"]})["cancelled"] is True
            sent.append((time.monotonic(), params["message"]))
        elif sent:
            sent.append((time.monotonic(), params["message"]))

    try:
        params = {"image_base64": base64.b64encode(photo_bytes()).decode(), "category": "table", "steps": 1000,
                  "guidance": False}
        with client.Client(address, TOKEN, timeout=60) as c:
            with pytest.raises(client.ServerError) as e:
                c.call("predict", params, progress=cancel_once_sampling, timeout=60)
            answered = time.monotonic()
            assert e.value.code == protocol.CANCELLED
            assert answered - sent[0][0] < 5.0
            assert "step 1000 of 1000" not in " ".join(message for _, message in sent)  # stopped mid-sampling
            assert c.call("health")["queue"] == {"waiting": 0, "limit": service.DEFAULT_QUEUE, "running": False}
        assert server.jobs == {}
    finally:
        server.shutdown()


def test_predict_builds_only_in_the_kernel_child_and_stops_at_keep(kernel, monkeypatch):
    """Stage 2 leaves the build to the guarded kernel child (an in-process build here would
    fail the request), and `keep` stops building once that many candidates are built."""
    import img2cad.kernel

    def unguarded(prog):
        raise AssertionError("built in the server process")

    monkeypatch.setattr(img2cad.kernel, "build", unguarded)
    models = pipeline.Models(DiscStructure, tiny_assembler)
    server = service.Server(TOKEN, pipeline.Pipeline(models, kernel).methods(), models.describe)
    address = server.listen_tcp("127.0.0.1", 0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        params = {"image_base64": base64.b64encode(photo_bytes()).decode(), "category": "table", "steps": 4,
                  "candidates": 3, "formats": ["stl"]}
        with client.Client(address, TOKEN, timeout=60) as c:
            every = c.call("predict", params, timeout=60)
            built = []
            one = c.call("predict", dict(params, keep=1), progress=lambda p: built.append(p["stage"] == "build"),
                         timeout=60)
        assert len(every["candidates"]) == 3 and len(one["candidates"]) == 1 and sum(built) == 1
        assert one["candidates"][0]["program"] == every["candidates"][0]["program"]  # the most typical sample
        for candidate in every["candidates"]:
            assert candidate["solids"] == 1 and base64.b64decode(candidate["stl"])[80:84] != b"\0\0\0\0"
    finally:
        server.shutdown()


def test_a_request_whose_samples_all_fail_draws_again_with_new_seeds(kernel, monkeypatch):
    from img2cad.stage2 import assembler

    seeds, good = [], {"from": 1}
    exact = encoding.encode(disc_table())
    tiny = tiny_assembler("table")

    def drawn(model, batch, seed=0, **kw):
        """Every sample unbuildable (not finite) until draw number good["from"]."""
        seeds.append(seed)
        t = encoding.template(structure.structure_of(disc_table()))
        x = tiny.standardiser.forward(t, exact) if len(seeds) > good["from"] else np.full(t.mask.shape, np.nan)
        return torch.from_numpy(np.asarray(x, np.float32)).expand(batch.mask.shape).clone()

    monkeypatch.setattr(assembler.flow, "sample", drawn)
    models = pipeline.Models(DiscStructure, lambda category: tiny)
    server = service.Server(TOKEN, pipeline.Pipeline(models, kernel).methods(), models.describe)
    address = server.listen_tcp("127.0.0.1", 0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        params = {"image_base64": base64.b64encode(photo_bytes()).decode(), "category": "table", "seed": 5,
                  "formats": []}
        with client.Client(address, TOKEN, timeout=60) as c:
            reply = c.call("predict", params, timeout=60)
            assert seeds == [5, 1005] and len(reply["candidates"]) == 1
            assert [r["attempt"] for r in reply["rejected"]] == [0] and "finite" in reply["rejected"][0]["error"]
            seeds.clear()
            good["from"] = 99
            with pytest.raises(client.ServerError) as e:
                c.call("predict", params, timeout=60)
            assert e.value.code == protocol.BAD_INPUT and "no candidate could be built" in e.value.message
            assert seeds == [5, 1005, 2005]  # gave up after pipeline.RESAMPLES new draws
    finally:
        server.shutdown()


def test_builds_queued_with_large_requests_and_replies_do_not_deadlock():
    """Four builds with a noisy photo each (0.8 MB in, an overlay of more than 0.5 MB out) are queued before
    the first reply is read: far more than the pipes hold, in both directions at once."""
    worker = kernel_worker.KernelWorker()
    rng = np.random.default_rng(0)
    photo = rng.integers(0, 256, (512, 512, 3), dtype=np.uint8)
    mask = np.zeros((512, 512), bool)
    mask[100:400, 150:350] = True
    results = []

    def queue_then_collect():
        for width in (400.0, 500.0, 600.0, 700.0):
            worker.submit({"program": box_program(width), "formats": ["stl", "overlay"], "photo": photo, "mask": mask})
        results.extend(worker.collect(time.monotonic() + 120, lambda: None) for _ in range(4))

    thread = threading.Thread(target=queue_then_collect, daemon=True)
    try:
        thread.start()
        thread.join(120)
        assert not thread.is_alive(), "parent and kernel child deadlocked"
    finally:
        worker.stop()  # also unblocks a deadlocked send
    assert [r["volume"] for r in results] == pytest.approx([w * 300 * 40 for w in (400.0, 500.0, 600.0, 700.0)])
    assert all(len(r["overlay"]) > 500_000 for r in results)


def test_a_crash_fails_only_its_build_and_the_queued_ones_go_to_a_fresh_child():
    worker = kernel_worker.KernelWorker()
    try:
        worker.submit({"program": box_program(400.0), "formats": [], "stem": "first"})
        worker.submit({"program": box_program(500.0), "formats": []})
        os.kill(worker._process.pid, 9)  # the child dies (as OCCT can make it) with both builds queued
        with pytest.raises(protocol.RpcError) as e:
            worker.collect(time.monotonic() + 60, lambda: None)
        assert e.value.code == protocol.BAD_INPUT and "crashed" in e.value.message and "first" in e.value.message
        assert worker.collect(time.monotonic() + 120, lambda: None)["volume"] == pytest.approx(500.0 * 300 * 40)
        assert worker.pending == 0
    finally:
        worker.stop()
