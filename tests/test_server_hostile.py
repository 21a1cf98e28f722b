"""The server against hostile or careless peers (issue 19): idle and slow connections, floods
of them, large lines before the token, half-closed connections, deeply nested JSON, a Unix
socket path that is not a stale socket, and bad `img2cad serve` options. The limits are made
short through service.Limits so that every test takes well under a second or two."""

import io
import json
import os
import select
import socket
import subprocess
import sys
import threading
import time

import pytest

from freecad_img2cad import client
from img2cad import cli
from img2cad.server import protocol, service

TOKEN = "hostile-test-token"


def pause(params, job):
    """Work that takes `seconds`, reporting progress (a checkpoint) every 50 ms."""
    end = time.monotonic() + params.get("seconds", 0.3)
    while time.monotonic() < end:
        job.progress("pause", 0.5)
        time.sleep(0.05)
    return {"paused": True}


METHODS = {"echo": lambda params, job: params, "pause": pause}


@pytest.fixture
def serve():
    """serve(**limits) -> (server, address, log): a server with trivial methods, stopped after the test."""
    started = []

    def start(**limits):
        log = io.StringIO()
        server = service.Server(TOKEN, METHODS, limits=service.Limits(**limits), log=log)
        address = server.listen_tcp("127.0.0.1", 0)
        threading.Thread(target=server.serve_forever, daemon=True).start()
        started.append(server)
        return server, address, log

    yield start
    for server in started:
        server.shutdown()


def connect(address):
    host, port = address.split(":")
    return socket.create_connection((host, int(port)), timeout=10)


def line(method, params=None, token=TOKEN, rid=1, token_first=True):
    members = [("jsonrpc", "2.0"), ("id", rid), ("method", method), ("params", params or {})]
    if token is not None:
        members.insert(0 if token_first else len(members), ("token", token))
    return json.dumps(dict(members)).encode() + b"\n"


def replies_until_closed(sock, timeout=5.0):
    """Every message the server sends until it closes the connection (fails if it does not within `timeout`)."""
    sock.settimeout(timeout)
    data = b""
    while True:
        chunk = sock.recv(65536)
        if not chunk:
            return [json.loads(text) for text in data.splitlines()]
        data += chunk


def reply(reader):
    """The next message that is not a progress notification."""
    while True:
        message = json.loads(reader.readline())
        if message.get("method") != "progress":
            return message


# ----------------------------------------------------------------------------- 1: connection slots


def test_an_idle_connection_without_the_token_is_closed_at_the_auth_deadline(serve):
    _, address, _ = serve(auth_timeout_s=0.3)
    started = time.monotonic()
    with connect(address) as sock:
        replies = replies_until_closed(sock, timeout=3)
    assert 0.25 < time.monotonic() - started < 1.5
    assert replies == [{"jsonrpc": "2.0", "id": None, "error": {"code": protocol.UNAUTHORIZED, "message":
                        "no request with the right token within 0.3 s; closing the connection"}}]


def test_a_trickling_connection_without_the_token_is_closed_at_the_auth_deadline_too(serve):
    _, address, _ = serve(auth_timeout_s=0.3)
    started = time.monotonic()
    with connect(address) as sock:
        try:
            while time.monotonic() - started < 3:  # a byte every 50 ms: no read ever waits long
                sock.sendall(b"{")
                time.sleep(0.05)
        except OSError:  # the server has closed it
            pass
    assert time.monotonic() - started < 1.5


def test_a_flood_of_idle_connections_does_not_lock_out_the_token_holder(serve):
    _, address, _ = serve(auth_timeout_s=60)  # no help from the deadline: the per-peer share does it
    idle = [connect(address) for _ in range(service.Limits.connections)]
    share = service.Limits.unauthenticated_per_peer
    deadline = time.monotonic() + 5
    ended = []
    while len(ended) < len(idle) - share and time.monotonic() < deadline:  # the oldest make room at once
        ended = select.select(idle, [], [], 0.1)[0]
    assert len(ended) == len(idle) - share
    started = time.monotonic()
    with client.Client(address, TOKEN) as c:
        assert c.call("health", timeout=2)["status"] == "ok"
        assert time.monotonic() - started < 1.0
        more = [connect(address) for _ in range(2 * share)]  # an authenticated connection is never made room for
        assert c.call("health", timeout=2)["status"] == "ok"
    for sock in idle + more:
        sock.close()


def test_an_authenticated_connection_that_goes_quiet_is_closed_after_the_idle_timeout(serve):
    _, address, _ = serve(idle_timeout_s=0.3)
    with connect(address) as sock:
        sock.sendall(line("health"))
        started = time.monotonic()
        replies = replies_until_closed(sock, timeout=3)
    assert replies[0]["result"]["status"] == "ok"
    assert replies[1]["error"]["code"] == protocol.TIME_LIMIT
    assert "nothing received for 0.3 s; closing the connection" in replies[1]["error"]["message"]
    assert 0.25 < time.monotonic() - started < 1.5


# ----------------------------------------------------------------------------- 2: memory before the token


def test_a_long_line_without_the_token_is_refused_without_waiting_for_its_end(serve):
    _, address, _ = serve()
    with connect(address) as sock:
        sock.sendall(b'{"jsonrpc": "2.0", "id": 1, "params": [' + b"{}," * 30000)  # 90 kB, no newline yet
        replies = replies_until_closed(sock, timeout=3)
    assert replies[0]["error"]["code"] == protocol.UNAUTHORIZED
    assert 'no token in the first 65536 bytes' in replies[0]["error"]["message"]
    assert 'put "token" first' in replies[0]["error"]["message"]


def test_a_long_first_request_is_served_when_its_token_comes_first(serve):
    _, address, _ = serve()
    blob = "x" * 300_000
    with connect(address) as sock:
        sock.sendall(line("echo", {"blob": blob}))
        assert reply(sock.makefile("rb"))["result"] == {"blob": blob}
    with client.Client(address, TOKEN) as c:  # the client writes the token first
        assert c.call("echo", {"blob": blob}) == {"blob": blob}
    with connect(address) as sock:  # the token last still works for the usual small request
        sock.sendall(line("health", token_first=False))
        assert json.loads(sock.makefile("rb").readline())["result"]["status"] == "ok"
    with connect(address) as sock:
        sock.sendall(line("echo", {"blob": blob}, token_first=False))
        assert replies_until_closed(sock)[0]["error"]["code"] == protocol.UNAUTHORIZED


def test_once_authenticated_a_connection_may_send_long_lines(serve):
    _, address, _ = serve()
    blob = "y" * 300_000
    with connect(address) as sock:
        sock.sendall(line("health", token_first=False) + line("echo", {"blob": blob}, rid=2, token_first=False))
        reader = sock.makefile("rb")
        assert reply(reader)["id"] == 1
        assert reply(reader)["result"] == {"blob": blob}


# ----------------------------------------------------------------------------- 7: half-closed connections


def test_a_client_that_closes_its_sending_side_still_gets_its_reply(serve):
    server, address, _ = serve()
    with connect(address) as sock:
        sock.sendall(line("pause", {"seconds": 0.3}))
        sock.shutdown(socket.SHUT_WR)  # what `nc -N` does after the last line
        replies = replies_until_closed(sock)
    assert replies[-1] == {"jsonrpc": "2.0", "id": 1, "result": {"paused": True}}
    assert server.jobs == {}


def test_a_client_that_has_gone_has_its_work_cancelled(serve):
    server, address, _ = serve()
    sock = connect(address)
    sock.sendall(line("pause", {"seconds": 10}))
    sock.recv(1)  # the job is queued ("queued" notification)
    sock.close()
    deadline = time.monotonic() + 2
    while server.jobs and time.monotonic() < deadline:
        time.sleep(0.02)
    assert server.jobs == {}  # stopped at a checkpoint, long before its 10 s


# ----------------------------------------------------------------------------- 8: deep nesting


def test_deeply_nested_json_gets_a_parse_error_and_the_connection_goes_on(serve, capsys):
    _, address, log = serve()
    deep = [b"[" * 1000, line("health").rstrip(b"\n"),  # before the token, then after it (longer lines)
            b"[" * 100_000, b'{"a":' * 1000, b"[" * 200 + b"]" * 200,
            line("echo", {"a": json.loads("[" * 100 + "]" * 100)}).rstrip(b"\n")]
    with connect(address) as sock:
        sock.sendall(b"\n".join(deep) + b"\n" + line("echo", {"a": [[[[1]]]]}, rid=9))
        reader = sock.makefile("rb")
        replies = [reply(reader) for _ in range(len(deep) + 1)]
    assert replies[1]["result"]["status"] == "ok" and replies[-1]["result"] == {"a": [[[[1]]]]}
    for answer in replies[:1] + replies[2:-1]:
        assert answer["error"] == {"code": protocol.PARSE_ERROR,
                                   "message": "not a JSON line: nested more than 64 levels deep"}
    assert "Traceback" not in log.getvalue() + capsys.readouterr().err


def test_a_request_naming_a_member_twice_is_refused():
    # Two JSON readers would read two different programs from `"distance": -25, "distance": 25`.
    line_text = b'{"jsonrpc": "2.0", "id": 1, "method": "build", "params": {"d": -25, "d": 25}, "token": "t"}'
    with pytest.raises(protocol.RpcError) as e:
        protocol.parse_request(line_text)
    assert e.value.code == protocol.PARSE_ERROR and "'d' appears more than once" in e.value.message


# ----------------------------------------------------------------------------- 5: --unix PATH


def test_a_unix_path_that_is_not_a_stale_socket_is_left_alone(tmp_path):
    server = service.Server(TOKEN, METHODS)
    regular = tmp_path / "notes.txt"
    regular.write_text("keep me")
    with pytest.raises(OSError, match="not a socket"):
        server.listen_unix(str(regular))
    assert regular.read_text() == "keep me"

    live = tmp_path / "live.sock"
    listening = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listening.bind(str(live))
    listening.listen(1)
    with pytest.raises(OSError, match="another server is listening"):
        server.listen_unix(str(live))
    listening.close()  # now a stale socket file: nobody listens
    address = server.listen_unix(str(live))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        with client.Client(address, TOKEN) as c:
            assert c.call("health")["status"] == "ok"
    finally:
        server.shutdown()


def test_serve_refuses_a_unix_path_that_is_a_file(tmp_path):
    regular = tmp_path / "important.txt"
    regular.write_text("keep me")
    done = subprocess.run([sys.executable, "-m", "img2cad.cli", "serve", "--lazy", "--unix", str(regular)],
                          env=dict(os.environ, IMG2CAD_RUNTIME_DIR=str(tmp_path / "run")), capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 1 and done.stdout == ""
    assert "cannot listen on %s: it exists and is not a socket" % regular in done.stderr
    assert regular.read_text() == "keep me"


# ----------------------------------------------------------------------------- 11: options


@pytest.mark.parametrize("option, value, reason", [
    ("--port", "99999", "not a TCP port"), ("--port", "-1", "not a TCP port"), ("--port", "http", "an integer"),
    ("--queue", "0", "at least 1"), ("--time-limit", "-1", "above 0"), ("--time-limit", "0", "above 0"),
    ("--time-limit", "nan", "finite"), ("--time-limit", "inf", "finite")])
def test_serve_options_out_of_range_are_usage_errors(option, value, reason, capsys):
    with pytest.raises(SystemExit) as e:
        cli.parser().parse_args(["serve", option, value])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "argument %s:" % option in err and reason in err and "Traceback" not in err


def test_serve_on_every_interface_warns_that_the_token_travels_in_clear(tmp_path):
    env = dict(os.environ, IMG2CAD_RUNTIME_DIR=str(tmp_path))
    process = subprocess.Popen([sys.executable, "-m", "img2cad.cli", "serve", "--lazy", "--port", "0",
                                "--host", "0.0.0.0", "--allow-remote"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, text=True)
    try:
        first = json.loads(process.stdout.readline())
        with client.Client.from_token_file("127.0.0.1:" + first["address"].rsplit(":", 1)[1],
                                           first["token_file"]) as c:
            c.call("shutdown")
        assert process.wait(timeout=30) == 0
        err = process.stderr.read()
        assert "warning: listening on 0.0.0.0" in err and "unencrypted" in err
    finally:
        process.kill()
        process.wait()
