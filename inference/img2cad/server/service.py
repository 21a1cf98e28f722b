"""The inference server: JSON-RPC 2.0 lines on a loopback TCP or Unix socket.

One thread per connection reads requests; `health`, `cancel` and `shutdown` are answered at
once, the work methods (`build`, `predict`, supplied by the caller) go into a bounded queue
served by ONE worker thread, so the warm models never run twice at the same time on a small
machine and a flood of requests gets a quick "busy" instead of piling up. Work reports
progress as notifications on the requesting connection. A request stops at its next
checkpoint when it is cancelled, when its client disconnects or when its time is up. A bad
request gets an error reply; nothing a client sends can stop the server except `shutdown`
with the right token.
"""

import itertools
import os
import queue
import select
import socket
import socketserver
import sys
import threading
import time
import traceback

from . import auth, protocol
from .protocol import RpcError

VERSION = 1
DEFAULT_QUEUE = 8
DEFAULT_TIME_LIMIT = 300.0  # s per request, from its arrival (stage 2 takes tens of seconds on 2 busy cores)
DEFAULT_CONNECTIONS = 64  # open at once; more are answered "busy" and closed
SEND_TIMEOUT_S = 30.0  # a client that stops reading for this long is dropped, not waited for
WAIT_POLL_S = 0.05
IMMEDIATE = ("health", "cancel", "shutdown")


class Job:
    """One queued request. `check()` is the checkpoint work calls between steps."""

    def __init__(self, number, request, connection, time_limit):
        self.number, self.request, self.connection = number, request, connection
        self.deadline = time.monotonic() + time_limit
        self.cancel_reason = None
        self.done = threading.Event()
        self.reply = None

    def cancel(self, reason):
        if self.cancel_reason is None:
            self.cancel_reason = reason

    def check(self):
        if self.cancel_reason is not None:
            raise RpcError(protocol.CANCELLED, "request cancelled: %s" % self.cancel_reason)
        if time.monotonic() > self.deadline:
            raise RpcError(protocol.TIME_LIMIT, "request ran out of time")

    def progress(self, stage, fraction, message=""):
        """Send a progress notification (then check for cancellation)."""
        self.notify({"stage": stage, "fraction": round(float(fraction), 4), "message": message})
        self.check()

    def notify(self, params):
        params = dict(params, id=self.request.id, job=self.number)
        if not self.connection.send(protocol.notification_line("progress", params)):
            self.cancel("the client disconnected")


class Connection:
    """Writes to one client from several threads; remembers when the client has gone.

    Sends never block longer than SEND_TIMEOUT_S: the worker thread sends progress, and a
    client that stops reading must not stall everybody else's requests."""

    def __init__(self, sock):
        self.sock = sock
        self.lock = threading.Lock()
        self.alive = True

    def send(self, data):
        with self.lock:
            if not self.alive:
                return False
            view, deadline = memoryview(data), time.monotonic() + SEND_TIMEOUT_S
            try:
                while view:
                    try:
                        view = view[self.sock.send(view, socket.MSG_DONTWAIT):]
                    except BlockingIOError:
                        left = deadline - time.monotonic()
                        if left <= 0 or not select.select([], [self.sock], [], left)[1]:
                            raise OSError("the client stopped reading")
            except OSError:
                self.alive = False
        return self.alive


class Server:
    """The server logic, independent of the socket kind.

    `methods` maps a method name to fn(params, job) -> JSON-able result; `describe()` returns
    what `health` reports about the models."""

    def __init__(self, token, methods, describe=dict, queue_size=DEFAULT_QUEUE, time_limit=DEFAULT_TIME_LIMIT,
                 max_request=protocol.MAX_REQUEST_BYTES, max_connections=DEFAULT_CONNECTIONS, allow_remote=False,
                 log=sys.stderr):
        self.token, self.methods, self.describe = token, dict(methods), describe
        self.time_limit, self.max_request, self.allow_remote, self.log = time_limit, max_request, allow_remote, log
        self.queue = queue.Queue(maxsize=queue_size)
        self.jobs = {}  # number -> Job, while queued or running
        self.jobs_lock = threading.Lock()
        self.numbers = itertools.count(1)
        self.started = time.monotonic()
        self.running = None
        self.socket_server = None
        self.address = None
        self.stopping = threading.Event()
        self.connection_slots = threading.BoundedSemaphore(max_connections)
        self.worker = threading.Thread(target=self._work, name="img2cad-worker", daemon=True)
        self.worker.start()

    # ---------------------------------------------------------------- sockets

    def listen_tcp(self, host="127.0.0.1", port=0):
        auth.check_bind_host(host, self.allow_remote)
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        server_class = type("TCPServer", (socketserver.ThreadingTCPServer,),
                            {"address_family": family, "allow_reuse_address": True, "daemon_threads": True})
        self.socket_server = server_class((host, port), self._handler_class(), bind_and_activate=True)
        bound = self.socket_server.server_address
        self.address = "%s:%d" % (("[%s]" % bound[0]) if family == socket.AF_INET6 else bound[0], bound[1])
        return self.address

    def listen_unix(self, path):
        if os.path.exists(path):
            os.unlink(path)  # a stale socket of a server that died
        server_class = type("UnixServer", (socketserver.ThreadingUnixStreamServer,), {"daemon_threads": True})
        old = os.umask(0o177)  # the socket file is the user's only
        try:
            self.socket_server = server_class(path, self._handler_class())
        finally:
            os.umask(old)
        self.address = "unix:" + path
        return self.address

    def serve_forever(self):
        try:
            self.socket_server.serve_forever(poll_interval=0.2)
        finally:
            self.socket_server.server_close()
            if self.address.startswith("unix:") and os.path.exists(self.address[5:]):
                os.unlink(self.address[5:])

    def shutdown(self):
        """Stop accepting and cancel queued and running work (callable from any thread)."""
        self.stopping.set()
        with self.jobs_lock:
            for job in self.jobs.values():
                job.cancel("the server is shutting down")
        threading.Thread(target=self.socket_server.shutdown, daemon=True).start()

    def _handler_class(self):
        server = self

        class Handler(socketserver.BaseRequestHandler):
            def handle(self):
                server.handle_connection(self.request, self.client_address)

        return Handler

    # ---------------------------------------------------------------- one connection

    def handle_connection(self, sock, peer):
        if isinstance(peer, tuple) and not (self.allow_remote or auth.is_loopback(peer[0])):
            self.log.write("refused a connection from %s (not a loopback address)\n" % peer[0])
            return
        if not self.connection_slots.acquire(blocking=False):
            Connection(sock).send(protocol.error_line(None, protocol.BUSY, "too many open connections; try again later"))
            return
        try:
            self._serve_connection(sock)
        finally:
            self.connection_slots.release()

    def _serve_connection(self, sock):
        connection = Connection(sock)
        reader = protocol.LineReader(sock, self.max_request)
        while connection.alive and not self.stopping.is_set():
            line = self._next_line(reader, connection)
            if line is None:
                return
            job = self.dispatch(line, connection)
            if job is not None and not self._wait(job, reader, connection):
                return

    def _next_line(self, reader, connection):
        """The next non-empty line, or None when the client has gone or broke the size limit."""
        while True:
            try:
                line = reader.read_line()
            except protocol.MessageTooLarge as e:
                connection.send(protocol.error_line(None, protocol.INVALID_REQUEST, "%s; closing the connection" % e))
                return None
            except OSError:
                return None
            if line is None or line.strip():
                return line

    def _wait(self, job, reader, connection):
        """Wait for `job`, answering immediate requests meanwhile; False if the client left."""
        while not job.done.wait(WAIT_POLL_S):
            try:
                pending = reader.pending(0)
            except (OSError, ValueError):
                pending = True
            if not pending:
                continue
            line = self._next_line(reader, connection)
            if line is None:
                job.cancel("the client disconnected")
                return False
            self.dispatch(line, connection, busy_with=job)
        connection.send(job.reply)
        return True

    def dispatch(self, line, connection, busy_with=None):
        """Answer one line. Returns the queued Job for a work method, else None."""
        try:
            request = protocol.parse_request(line)
        except RpcError as e:
            connection.send(protocol.error_line((e.data or {}).get("id"), e.code, e.message))
            return None
        try:
            if not auth.token_matches(self.token, request.token):
                raise RpcError(protocol.UNAUTHORIZED, "missing token" if request.token is None else "wrong token")
            if request.method in IMMEDIATE:
                result = getattr(self, "_" + request.method)(request.params)
            elif request.method not in self.methods:
                raise RpcError(protocol.METHOD_NOT_FOUND, "unknown method %r (known: %s)" % (
                    request.method, ", ".join(IMMEDIATE + tuple(self.methods))))
            elif busy_with is not None:
                raise RpcError(protocol.BUSY, "this connection is waiting for request %r; send %s on another "
                               "connection" % (busy_with.request.id, request.method))
            elif request.id is None:
                raise RpcError(protocol.INVALID_REQUEST, "%s needs an id: its reply is the result" % request.method)
            else:
                return self._submit(request, connection)
        except RpcError as e:
            if request.id is not None:
                connection.send(protocol.error_line(request.id, e.code, e.message, e.data))
            return None
        if request.id is not None:
            connection.send(protocol.result_line(request.id, result))
        return None

    # ---------------------------------------------------------------- methods

    def _health(self, params):
        with self.jobs_lock:
            waiting = sum(1 for j in self.jobs.values() if j is not self.running)
        return {"status": "ok", "version": VERSION, "pid": os.getpid(), "address": self.address,
                "uptime_s": round(time.monotonic() - self.started, 3), "methods": list(IMMEDIATE + tuple(self.methods)),
                "queue": {"waiting": waiting, "limit": self.queue.maxsize, "running": self.running is not None},
                "models": self.describe()}

    def _cancel(self, params):
        number = protocol.param(params, "job", int, low=1, high=2 ** 62)
        with self.jobs_lock:
            job = self.jobs.get(number)
        if job is None:
            return {"job": number, "cancelled": False, "reason": "no such job queued or running"}
        job.cancel(protocol.param(params, "reason", str, default="cancel request"))
        return {"job": number, "cancelled": True}

    def _shutdown(self, params):
        self.shutdown()
        return {"stopping": True}

    # ---------------------------------------------------------------- the queue and its worker

    def _submit(self, request, connection):
        limit = protocol.param(request.params, "time_limit", (int, float), default=self.time_limit,
                               low=0.1, high=self.time_limit)
        job = Job(next(self.numbers), request, connection, limit)
        with self.jobs_lock:
            try:
                self.queue.put_nowait(job)
            except queue.Full:
                raise RpcError(protocol.BUSY, "the server is busy (%d requests waiting); try again later"
                               % self.queue.maxsize) from None
            self.jobs[job.number] = job
            position = len(self.jobs) - 1
        job.notify({"stage": "queued", "fraction": 0.0, "message": "%d request(s) ahead" % position})
        return job

    def run_on_worker(self, fn):
        """Run fn() on the worker thread, between requests (e.g. loading the models)."""
        self.queue.put(fn)

    def _work(self):
        while True:
            job = self.queue.get()
            if not isinstance(job, Job):
                self._run_internal(job)
                continue
            self.running = job
            try:
                job.check()
                result = self.methods[job.request.method](job.request.params, job)
                job.check()  # cancelled at the very end still means cancelled
                job.reply = protocol.result_line(job.request.id, result)
            except RpcError as e:
                job.reply = protocol.error_line(job.request.id, e.code, e.message, e.data)
            except Exception as e:  # a bug in the work: report it, keep serving
                traceback.print_exc(file=self.log)
                job.reply = protocol.error_line(job.request.id, protocol.INTERNAL_ERROR,
                                                "internal error: %s: %s" % (type(e).__name__, e))
            finally:
                self.running = None
                with self.jobs_lock:
                    self.jobs.pop(job.number, None)
                job.done.set()

    def _run_internal(self, fn):
        try:
            fn()
        except Exception:
            traceback.print_exc(file=self.log)
