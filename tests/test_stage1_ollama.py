"""The Ollama-compatible backend against a local server that speaks the protocol."""
import base64
import json
import socket
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest

from img2cad.stage1 import ollama, predictor

ANSWER = "```\n@category table\n# top\n<SOL>\nL\nL\nL\nL\nE\n\n# leg\n<SOL>\nR\nE\n\n# leg\n<SOL>\nR\nE\n```\n"
IMAGE = np.full((40, 30, 3), 200, np.uint8)


class FakeOllama(ThreadingHTTPServer):
    """Replies from a script: per request a (status, body bytes, delay seconds)."""

    def __init__(self, replies):
        super().__init__(("127.0.0.1", 0), Handler)
        self.replies, self.requests = list(replies), []
        self.daemon_threads = True

    @property
    def url(self):
        return "http://127.0.0.1:%d" % self.server_address[1]


class Handler(BaseHTTPRequestHandler):
    def do_POST(self):
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        self.server.requests.append((self.path, body))
        status, data, delay = self.server.replies.pop(0) if self.server.replies else (500, b"{}", 0)
        time.sleep(delay)
        try:
            self.send_response(status)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)
        except (BrokenPipeError, ConnectionResetError):
            pass

    def log_message(self, *args):
        pass


@pytest.fixture
def serve():
    servers = []

    def start(*replies):
        server = FakeOllama(replies)
        threading.Thread(target=server.serve_forever, daemon=True).start()
        servers.append(server)
        return server

    yield start
    for server in servers:
        server.shutdown()
        server.server_close()


def chat(text):
    return 200, json.dumps({"model": "m", "message": {"role": "assistant", "content": text}, "done": True}).encode(), 0


class Identity:
    """A label mapper without MiniLM (the labels in these answers are exact vocabulary)."""

    def map(self, name, category):
        return name, None


def test_chat_answer_becomes_a_structure_and_the_request_follows_the_protocol(serve):
    server = serve(chat(ANSWER))
    pred = predictor.load_predictor("ollama", model="llama3.2-vision", url=server.url, mapper=Identity())
    [found] = pred.predict(IMAGE, "table")
    assert [p.name for p in found.structure.parts] == ["top_0", "leg_0", "leg_1"]
    assert found.source == "ollama:llama3.2-vision" and found.structure.category == "table"
    path, body = server.requests[0]
    assert path == "/api/chat" and body["model"] == "llama3.2-vision" and body["stream"] is False
    message = body["messages"][0]
    assert "table" in message["content"] and "<SOL>" in message["content"]
    png = base64.b64decode(message["images"][0])
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_generate_endpoint(serve):
    server = serve((200, json.dumps({"response": ANSWER, "done": True}).encode(), 0))
    pred = ollama.OllamaPredictor("llava", server.url, endpoint="generate", mapper=Identity())
    assert len(pred.predict(IMAGE, "table")[0].structure.parts) == 3
    assert server.requests[0][0] == "/api/generate" and "prompt" in server.requests[0][1]


def test_timeout_is_a_clear_error(serve):
    server = serve(chat(ANSWER)[:2] + (2.0,))
    pred = ollama.OllamaPredictor("m", server.url, timeout=0.3, mapper=Identity())
    with pytest.raises(ollama.BackendError, match="timeout"):
        pred.predict(IMAGE, "table")


def test_connection_refused_is_a_clear_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nobody listens there
    pred = ollama.OllamaPredictor("m", "http://127.0.0.1:%d" % port, timeout=5)
    with pytest.raises(ollama.BackendError, match="cannot connect.*refused"):
        pred.predict(IMAGE, "table")


@pytest.mark.parametrize("status", [404, 500])
def test_http_errors_name_status_and_message(serve, status):
    server = serve((status, json.dumps({"error": "model 'm' not found"}).encode(), 0))
    with pytest.raises(ollama.BackendError, match="HTTP %d.*model 'm' not found" % status):
        ollama.OllamaPredictor("m", server.url).predict(IMAGE, "table")


def test_garbage_replies_are_clear_errors(serve):
    server = serve((200, b"<html>hello</html>", 0), (200, b'{"done": true}', 0))
    pred = ollama.OllamaPredictor("m", server.url)
    with pytest.raises(ollama.BackendError, match="not JSON"):
        pred.predict(IMAGE, "table")
    with pytest.raises(ollama.BackendError, match="no message.content"):
        pred.predict(IMAGE, "table")


def test_unparseable_answer_is_retried_then_falls_back(serve):
    server = serve(chat("I cannot see any furniture."), chat("# top\nE\n"))

    class Fallback(predictor.StructurePredictor):
        def predict(self, image, category="auto", n=1):
            from freecad_img2cad import structure
            return [predictor.StructurePrediction(structure.parse("# top 0\n<SOL>\nR\nE\n", "table"), 0.0, "builtin")]

    pred = ollama.OllamaPredictor("m", server.url, fallback=Fallback(), mapper=Identity())
    [found] = pred.predict(IMAGE, "table")
    assert [p.name for p in found.structure.parts] == ["top_0"]
    assert any("did not parse" in n for n in found.notes) and any("built-in" in n for n in found.notes)
    assert "not valid" in server.requests[1][1]["messages"][0]["content"]  # the retry says why
