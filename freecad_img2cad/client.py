"""Client of the Img2CAD inference server, standard library only, so the same code runs in
the FreeCAD GUI (from a worker thread), in freecadcmd and in the venv.

Wire format (DESIGN.md "Socket contract"): one JSON-RPC 2.0 object per line, the token as a
top-level "token" member; long requests stream `progress` notifications before their reply.
A server is named by an address string: "127.0.0.1:PORT" or "unix:/path/to/socket".
"""

import itertools
import json
import os
import select
import socket
import subprocess
import threading
import time

CONNECT_TIMEOUT = 5.0  # s
MAX_REPLY_BYTES = 512 * 1024 * 1024  # replies carry meshes and STEP text
SERVER_FILE = "server.json"  # {"address", "token_file", "pid"} of the running server
LOG_FILE = "server.log"
STARTUP_TIMEOUT = 120.0  # s: the first line comes after the imports, before the models load


class ServerError(Exception):
    """The server answered with an error; `code` is the JSON-RPC error code."""

    def __init__(self, code, message, data=None):
        Exception.__init__(self, message)
        self.code, self.message, self.data = code, message, data


class ConnectionFailed(OSError):
    """No server at the address, or the connection broke before the reply arrived."""


def runtime_dir():
    """The per-user folder for the server's token and discovery files (created mode 0700)."""
    base = os.environ.get("IMG2CAD_RUNTIME_DIR")
    if not base:
        xdg = os.environ.get("XDG_RUNTIME_DIR")
        base = os.path.join(xdg, "img2cad") if xdg else os.path.join(os.path.expanduser("~"), ".cache", "img2cad")
    os.makedirs(base, mode=0o700, exist_ok=True)
    return base


def parse_address(text):
    """("unix", path) or ("tcp", (host, port)); ValueError naming the address when it is neither."""
    text = (text or "").strip()
    if text.startswith("unix:"):
        if not text[5:]:
            raise ValueError("server address %r: no socket path after 'unix:'" % text)
        return "unix", text[5:]
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError("server address %r: expected HOST:PORT (e.g. 127.0.0.1:8765) or unix:PATH" % text)
    return "tcp", (host.strip("[]"), int(port))


def read_token(path):
    try:
        with open(path, encoding="utf-8") as f:
            token = f.read().strip()
    except OSError as e:
        raise ConnectionFailed("token file %s: %s" % (path, e.strerror or e)) from None
    if not token:
        raise ConnectionFailed("token file %s is empty" % path)
    return token


def discovered_server():
    """(address, token_file) of the server recorded in the runtime folder, or None."""
    try:
        with open(os.path.join(runtime_dir(), SERVER_FILE), encoding="utf-8") as f:
            info = json.load(f)
        return info["address"], info["token_file"]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def start_server(python, options=(), timeout=STARTUP_TIMEOUT):
    """Start `python -m img2cad.cli serve --port 0 [options]` and wait for its first line.

    `python` is the interpreter of the Img2CAD venv, never FreeCAD's own executable (inside
    the GUI sys.executable is the FreeCAD binary). Returns (process, address, token_file);
    the server's log goes to server.log in the runtime folder."""
    if not python:
        raise ConnectionFailed("no Python interpreter configured to start the Img2CAD server")
    if "freecad" in os.path.basename(python).lower():
        raise ConnectionFailed("%s is FreeCAD, not the Python of the Img2CAD venv; set the interpreter "
                               "(e.g. .venv/bin/python) in the Img2CAD preferences" % python)
    log = open(os.path.join(runtime_dir(), LOG_FILE), "ab")
    try:
        process = subprocess.Popen([python, "-m", "img2cad.cli", "serve", "--port", "0"] + list(options),
                                   stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=log,
                                   start_new_session=True)
    except OSError as e:
        raise ConnectionFailed("cannot start the Img2CAD server with %s (%s)" % (python, e.strerror or e)) from None
    finally:
        log.close()
    line = _first_line(process, timeout)
    try:
        info = json.loads(line)
        return process, info["address"], info["token_file"]
    except (ValueError, KeyError, TypeError):
        process.kill()
        raise ConnectionFailed("the Img2CAD server started with %s printed %r instead of its address; see %s"
                               % (python, line[:200], os.path.join(runtime_dir(), LOG_FILE))) from None


def _first_line(process, timeout):
    deadline = time.monotonic() + timeout
    data = b""
    fd = process.stdout.fileno()
    while b"\n" not in data:
        left = deadline - time.monotonic()
        if left <= 0 or process.poll() is not None:
            process.kill()
            why = "did not start within %g s" % timeout if left <= 0 else "exited with code %s" % process.returncode
            raise ConnectionFailed("the Img2CAD server %s; see %s" % (why, os.path.join(runtime_dir(), LOG_FILE)))
        if select.select([fd], [], [], min(left, 0.2))[0]:
            chunk = os.read(fd, 4096)
            if not chunk:
                process.wait()  # it closed its stdout: it is exiting
            data += chunk
    return data.split(b"\n", 1)[0].decode("utf-8", "replace")


def connect(address=None, token_file=None, python=None, options=(), timeout=CONNECT_TIMEOUT):
    """A Client of the server at `address` (with `token_file`), else of the one recorded in the
    runtime folder if it answers, else of a new one started with `python` (when given).
    Returns (client, process): `process` is the server this call started, or None."""
    if address:
        if not token_file:
            found = discovered_server()
            token_file = found[1] if found and found[0] == address else None
        if not token_file:
            raise ConnectionFailed("no token file for the server at %s; give its token file" % address)
        return _greeted(Client.from_token_file(address, token_file, timeout), timeout), None
    found = discovered_server()
    if found:
        try:
            return _greeted(Client.from_token_file(found[0], found[1], timeout), timeout), None
        except (ConnectionFailed, ServerError):
            pass  # a stale record of a server that has gone
    if not python:
        raise ConnectionFailed("no Img2CAD server is running and no Python interpreter is configured to start one")
    process, address, token_file = start_server(python, options)
    return _greeted(Client.from_token_file(address, token_file, timeout), timeout), process


def _greeted(client, timeout):
    """`client` after one `health` call: the server closes a connection that has not shown its
    token within a few seconds, and a connection kept for later must not be one of those."""
    try:
        client.call("health", timeout=timeout)
    except BaseException:
        client.close()
        raise
    return client


class Client:
    """One connection; `call` is blocking and may be aborted from another thread with `abort`."""

    def __init__(self, address, token, timeout=CONNECT_TIMEOUT):
        kind, where = parse_address(address)
        self.address = address
        self._token = token
        self._ids = itertools.count(1)
        self._lock = threading.Lock()
        try:
            if kind == "unix":
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                self._sock.settimeout(timeout)
                self._sock.connect(where)
            else:
                self._sock = socket.create_connection(where, timeout=timeout)
        except OSError as e:
            raise ConnectionFailed("cannot connect to the Img2CAD server at %s (%s)" % (address, e.strerror or e)) from None
        self._file = self._sock.makefile("rb")
        self._aborted = False

    @classmethod
    def from_token_file(cls, address, token_file, timeout=CONNECT_TIMEOUT):
        return cls(address, read_token(token_file), timeout)

    def call(self, method, params=None, progress=None, timeout=None):
        """Send one request and return its result; `progress(params)` gets each notification.

        `timeout` is the longest silence between two messages (None: wait as long as it takes).
        Raises ServerError for an error reply, ConnectionFailed when the connection breaks."""
        with self._lock:
            request_id = next(self._ids)
            # the token first: a new connection's first 64 KiB must show it (a large photo follows)
            message = {"token": self._token, "jsonrpc": "2.0", "id": request_id, "method": method,
                       "params": params or {}}
            try:
                self._sock.settimeout(timeout)
                self._sock.sendall(json.dumps(message).encode("utf-8") + b"\n")
                while True:
                    reply = self._read_message()
                    if reply.get("method") == "progress" and "id" not in reply:
                        if progress is not None and isinstance(reply.get("params"), dict):
                            progress(reply["params"])
                        continue
                    if reply.get("id") == request_id:
                        return _result(reply)
            except socket.timeout:
                raise ConnectionFailed("the server at %s sent nothing for %g s" % (self.address, timeout)) from None
            except OSError as e:
                if self._aborted:
                    raise ConnectionFailed("request cancelled") from None
                raise ConnectionFailed("connection to %s broke (%s)" % (self.address, e.strerror or e)) from None

    def _read_message(self):
        line = self._file.readline(MAX_REPLY_BYTES + 1)
        if self._aborted:
            raise ConnectionFailed("request cancelled")
        if not line:
            raise ConnectionFailed("the server at %s closed the connection" % self.address)
        if not line.endswith(b"\n"):
            raise ConnectionFailed("reply from %s is larger than %d bytes" % (self.address, MAX_REPLY_BYTES))
        try:
            message = json.loads(line)
        except ValueError:
            raise ConnectionFailed("reply from %s is not JSON" % self.address) from None
        if not isinstance(message, dict):
            raise ConnectionFailed("reply from %s is not a JSON object" % self.address)
        return message

    def abort(self):
        """Break the connection from another thread: the blocked `call` raises ConnectionFailed
        and the server cancels the request (it notices the client has gone)."""
        self._aborted = True
        try:
            self._sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass

    def close(self):
        self._file.close()
        self._sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _result(reply):
    if "error" in reply:
        error = reply["error"] if isinstance(reply["error"], dict) else {}
        raise ServerError(error.get("code", 0), str(error.get("message", "unknown error")), error.get("data"))
    return reply.get("result")
