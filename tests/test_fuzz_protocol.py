"""Property-based fuzzing of the JSON-RPC framing and request parsing (hypothesis; the bounded
"ci" profile of conftest.py by default, HYPOTHESIS_PROFILE=long for a long run).

parse_request of any bytes, JSON value or nesting raises nothing but RpcError; LineReader over
a socket pair returns exactly the lines sent, or raises MessageTooLarge / TimeoutError as
documented (and reads on after a wider limit); a server answers every line or closes the
connection cleanly after saying why, and keeps serving."""

import json
import socket
import threading

import pytest
from hypothesis import given, strategies as st

from img2cad.server import protocol, service

TOKEN = "fuzz-token"

scalars = st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False) | st.text()
json_values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4)
                           | st.dictionaries(st.text(max_size=8), inner, max_size=4), max_leaves=25)
request_like = st.fixed_dictionaries({}, optional={
    "jsonrpc": st.sampled_from(["2.0", "1.0", 2.0]) | json_values,
    "id": st.integers() | st.text(max_size=8) | json_values,
    "method": st.sampled_from(["health", "cancel", "echo", "nope"]) | json_values,
    "params": st.dictionaries(st.sampled_from(["job", "reason", "x"]), json_values, max_size=3) | json_values,
    "token": st.sampled_from([TOKEN, "wrong"]) | json_values})


def parsed_or_rpc_error(line):
    """The Request of `line`, or None when it raised RpcError with a documented code."""
    try:
        request = protocol.parse_request(line)
    except protocol.RpcError as e:
        assert e.code in (protocol.PARSE_ERROR, protocol.INVALID_REQUEST) and e.message
        return None
    assert isinstance(request.method, str) and isinstance(request.params, dict)
    assert request.id is None or type(request.id) in (int, str)
    return request


@given(st.binary(max_size=2000))
def test_any_bytes_parse_or_raise_an_rpc_error(line):
    parsed_or_rpc_error(line)


@given(json_values | request_like)
def test_any_json_value_parses_or_raises_an_rpc_error(value):
    request = parsed_or_rpc_error(json.dumps(value).encode())
    if request is not None:
        assert value["jsonrpc"] == "2.0" and request.method == value["method"]


@given(st.integers(1, 3000), st.sampled_from([(b"[", b"]"), (b'{"a":', b"}")]), st.booleans())
def test_nesting_of_any_depth_parses_up_to_the_limit_and_is_a_parse_error_beyond(depth, brackets, closed):
    opener, closer = brackets
    inner = opener * depth + (b"0" + closer * depth if closed else b"")
    line = b'{"jsonrpc": "2.0", "method": "m", "params": {"a": ' + inner + (b"}}" if closed else b"")
    request = parsed_or_rpc_error(line)
    assert (request is not None) == (closed and depth + 2 <= protocol.MAX_NESTING)


chunks = st.lists(st.binary(max_size=120) | st.just(b"\n") | st.just(b"\n\n"), max_size=24)


def read_everything(pieces, limit, widened, close):
    """(lines, limits broken, how it ended) of a LineReader of `limit` on a socket pair that got
    `pieces` (then the end of the stream when `close`). After MessageTooLarge the limit becomes
    `widened`, as once a client has shown the token."""
    ours, theirs = socket.socketpair()
    for piece in pieces:  # a few kB: the socket buffer holds them, so no read waits for the writer
        theirs.sendall(piece)
    if close:
        theirs.shutdown(socket.SHUT_WR)
    reader = protocol.LineReader(ours, limit, idle_timeout=0.01)
    lines, too_large = [], []
    try:
        while True:
            try:
                line = reader.read_line()
            except protocol.MessageTooLarge:
                too_large.append(reader.limit)
                reader.limit = widened
                continue
            except TimeoutError:
                return lines, too_large, "timeout"
            if line is None:
                return lines, too_large, "end"
            lines.append(line)
    finally:
        ours.close()
        theirs.close()


@given(chunks, st.integers(1, 400), st.booleans())
def test_line_reader_returns_exactly_the_lines_sent_and_limits_each(pieces, limit, close):
    data = b"".join(pieces)
    lines, too_large, ending = read_everything(pieces, limit, widened=10 ** 6, close=close)
    parts = data.split(b"\n")  # the complete lines, then what follows the last newline
    assert lines == parts[:-1] and ending == ("end" if close else "timeout")
    assert too_large == ([limit] if any(len(part) > limit for part in parts) else [])


# ----------------------------------------------------------------------------- a real server


@pytest.fixture(scope="module")
def address():
    server = service.Server(TOKEN, {"echo": lambda params, job: params})
    where = server.listen_tcp("127.0.0.1", 0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield where
    server.shutdown()


raw_lines = st.binary(max_size=300).map(lambda b: b.replace(b"\n", b" "))
json_lines = (json_values | request_like).map(lambda v: json.dumps(v).encode())
deep_lines = st.integers(50, 5000).map(lambda d: b"[" * d)
long_lines = st.just(b'{"jsonrpc": "2.0", "params": "' + b"x" * (protocol.MAX_UNAUTHENTICATED_BYTES + 10))
SENTINEL = json.dumps({"token": TOKEN, "jsonrpc": "2.0", "id": "sentinel", "method": "health"}).encode()


def messages_until(sock, stop):
    """Every message the server sends until one satisfies `stop` or the connection ends."""
    reader = sock.makefile("rb")
    while True:
        try:
            text = reader.readline()
        except ConnectionResetError:  # closed with our unread lines still in its buffer
            return
        if not text:
            return
        assert text.endswith(b"\n")
        message = json.loads(text)
        yield message
        if stop(message):
            return


@given(st.lists(raw_lines | json_lines | deep_lines | long_lines, max_size=8))
def test_a_server_answers_every_line_or_closes_cleanly(address, lines):
    host, port = address.split(":")
    with socket.create_connection((host, int(port)), timeout=10) as sock:
        try:
            sock.sendall(b"".join(line + b"\n" for line in lines) + SENTINEL + b"\n")
        except OSError:
            pass  # closed before everything was sent (a long line before the token): read what came back
        received = list(messages_until(sock, lambda m: m.get("id") == "sentinel"))
    for message in received:
        assert isinstance(message, dict) and message["jsonrpc"] == "2.0"
        assert message.get("method") == "progress" or len({"result", "error"} & set(message)) == 1
    if not received or received[-1].get("id") != "sentinel":  # closed: the last word says why
        assert received[-1]["error"]["code"] == protocol.UNAUTHORIZED and "closing" in received[-1]["error"]["message"]
    with socket.create_connection((host, int(port)), timeout=10) as again:  # and the server goes on
        again.sendall(SENTINEL + b"\n")
        assert next(messages_until(again, lambda m: True))["result"]["status"] == "ok"
