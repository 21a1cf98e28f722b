"""JSON-RPC 2.0 over newline-delimited UTF-8 lines: parsing and checking requests, encoding
replies, and reading lines from a socket with a size limit and timeouts.

Nothing received is ever executed or unpickled: a request is JSON, checked member by member.
"""

import json
import math
import select
import time
from dataclasses import dataclass

from freecad_img2cad import program

MAX_REQUEST_BYTES = 64 * 1024 * 1024  # a base64 photo of a few tens of MB still fits
# Until a connection has shown the token, a line may be this long; a longer first request must
# carry "token" within these bytes (the client writes it first). Keeps token-less lines cheap.
MAX_UNAUTHENTICATED_BYTES = 64 * 1024
MAX_NESTING = 64  # arrays and objects inside one another; a program needs about a dozen

PARSE_ERROR = -32700
INVALID_REQUEST = -32600
METHOD_NOT_FOUND = -32601
INVALID_PARAMS = -32602
INTERNAL_ERROR = -32603
UNAUTHORIZED = -32001
BUSY = -32002
CANCELLED = -32003
TIME_LIMIT = -32004
BAD_INPUT = -32010  # an image that cannot be decoded, a program that cannot be built


class RpcError(Exception):
    def __init__(self, code, message, data=None):
        Exception.__init__(self, message)
        self.code, self.message, self.data = code, message, data


class MessageTooLarge(Exception):
    """A line went past the size limit. Its start stays buffered: the reader may go on with a
    larger limit, else the connection cannot be resynchronised."""


@dataclass(frozen=True)
class Request:
    id: object  # str, int or None (a notification)
    method: str
    params: dict
    token: object


def parse_request(line):
    """Request from one line (bytes, without the newline). Raises RpcError; its `data` member
    carries the request id when the line got that far."""
    message = _load(line)
    if not isinstance(message, dict):
        raise RpcError(INVALID_REQUEST, "a request must be a JSON object")
    request_id = message.get("id")
    if not (request_id is None or isinstance(request_id, str)
            or (isinstance(request_id, int) and not isinstance(request_id, bool))):
        raise RpcError(INVALID_REQUEST, "id must be a string or an integer")
    def bad(text):
        return RpcError(INVALID_REQUEST, text, {"id": request_id})
    if message.get("jsonrpc") != "2.0":
        raise bad('"jsonrpc" must be "2.0"')
    if not isinstance(message.get("method"), str):
        raise bad('"method" must be a string')
    params = message.get("params", {})
    if not isinstance(params, dict):
        raise bad('"params" must be an object (named parameters)')
    return Request(request_id, message["method"], params, message.get("token"))


def _load(line):
    """The JSON value of `line`; RpcError(PARSE_ERROR) for anything else, nesting too deep included
    (the parser's RecursionError would otherwise kill the thread, and deep values break later code)."""
    too_deep = RpcError(PARSE_ERROR, "not a JSON line: nested more than %d levels deep" % MAX_NESTING)
    try:
        value = json.loads(line.decode("utf-8"), parse_constant=_reject_constant, object_pairs_hook=_unique_members)
    except (UnicodeDecodeError, ValueError) as e:
        raise RpcError(PARSE_ERROR, "not a JSON line: %s" % e) from None
    except RecursionError:
        raise too_deep from None
    if _nested_deeper(value, MAX_NESTING):
        raise too_deep
    return value


def _nested_deeper(value, limit):
    """True when arrays and objects in `value` nest more than `limit` levels (walked without recursion)."""
    stack = [(value, 1)]
    while stack:
        item, depth = stack.pop()
        children = item.values() if isinstance(item, dict) else item if isinstance(item, list) else ()
        for child in children:
            if isinstance(child, (dict, list)):
                if depth >= limit:
                    return True
                stack.append((child, depth + 1))
    return False


def _reject_constant(name):
    raise ValueError("%s is not JSON" % name)


def _unique_members(pairs):
    """An object whose members are named once each: with a repeated name, two JSON readers could
    read two different requests (or programs) from one line."""
    obj = dict(pairs)
    if len(obj) != len(pairs):
        raise ValueError("the member %r appears more than once" % program.first_repeat([name for name, _ in pairs]))
    return obj


def result_line(request_id, result):
    return _line({"jsonrpc": "2.0", "id": request_id, "result": result})


def error_line(request_id, code, message, data=None):
    error = {"code": code, "message": message}
    if data is not None:
        error["data"] = data
    return _line({"jsonrpc": "2.0", "id": request_id, "error": error})


def notification_line(method, params):
    return _line({"jsonrpc": "2.0", "method": method, "params": params})


def _line(message):
    return json.dumps(message, separators=(",", ":"), allow_nan=False).encode("utf-8") + b"\n"


class LineReader:
    """Lines from a socket, never buffering more than `limit` bytes of one line.

    A read waits at most `idle_timeout` s for each chunk and never past `deadline` (a
    time.monotonic() value); either may be None (no limit). Both, and `limit`, may change
    between reads: the server widens them once a connection has shown the token."""

    def __init__(self, sock, limit=MAX_REQUEST_BYTES, idle_timeout=None, deadline=None):
        self.sock, self.limit, self.idle_timeout, self.deadline = sock, limit, idle_timeout, deadline
        self._buffer = bytearray()
        self._eof = False

    def pending(self, timeout):
        """True when a line (or the end of the stream) can be read without waiting longer than `timeout`."""
        return b"\n" in self._buffer or self._eof or _readable(self.sock, timeout)

    def buffered(self):
        """The bytes read but not yet returned: the start of the line being read."""
        return bytes(self._buffer)

    def read_line(self):
        """The next line without its newline, or None at the end of the stream.
        Raises MessageTooLarge past the limit, TimeoutError when a wait runs out."""
        while True:
            end = self._buffer.find(b"\n")
            if end >= 0:
                line = bytes(self._buffer[:end])
                del self._buffer[:end + 1]
                return line
            if len(self._buffer) > self.limit:
                raise MessageTooLarge("message larger than %d bytes" % self.limit)
            if self._eof:
                return None  # a last line without a newline is an incomplete message
            self._wait_for_data()
            chunk = self.sock.recv(min(1 << 20, self.limit + 1 - len(self._buffer)))
            if not chunk:
                self._eof = True
            self._buffer += chunk

    def _wait_for_data(self):
        timeout = self.idle_timeout
        if self.deadline is not None:
            left = max(0.0, self.deadline - time.monotonic())
            timeout = left if timeout is None else min(timeout, left)
        if timeout is not None and not _readable(self.sock, timeout):
            raise TimeoutError("no data for %g s" % timeout)


def _readable(sock, timeout):
    """True when `sock` has data, an end of stream or an error within `timeout` s (poll: no fd limit)."""
    poller = select.poll()
    poller.register(sock, select.POLLIN)
    return bool(poller.poll(math.ceil(timeout * 1000)))


# ----------------------------------------------------------------------------- parameters


def param(params, name, kind, default=None, choices=None, low=None, high=None):
    """params[name] checked against `kind` (and choices or a range); `default` when absent.
    Raises RpcError(INVALID_PARAMS) naming the parameter."""
    if name not in params or params[name] is None:
        if default is None:
            raise RpcError(INVALID_PARAMS, "params.%s is required" % name)
        return default
    value = params[name]
    ok = isinstance(value, kind) and not (isinstance(value, bool) and kind is not bool)
    if ok and kind in (int, float, (int, float)):
        ok = math.isfinite(value) and (low is None or value >= low) and (high is None or value <= high)
    if ok and choices is not None:
        ok = value in choices
    if not ok:
        expected = ("one of %s" % ", ".join(map(str, choices)) if choices else
                    "%s%s" % (_kind_name(kind), "" if low is None else " in [%g, %g]" % (low, high)))
        raise RpcError(INVALID_PARAMS, "params.%s must be %s, got %s" % (name, expected, _short(value)))
    return value


def _kind_name(kind):
    names = {str: "a string", int: "an integer", float: "a number", bool: "true or false", dict: "an object",
             list: "a list", (int, float): "a number"}
    return names.get(kind, str(kind))


def _short(value):
    text = json.dumps(value)
    return text if len(text) <= 60 else text[:57] + "..."
