"""The inference server: JSON-RPC 2.0 lines on a loopback TCP or Unix socket.

One thread per connection reads requests; `health`, `cancel` and `shutdown` are answered at
once, the work methods (`build`, `predict`, supplied by the caller) go into a bounded queue
served by ONE worker thread, so the warm models never run twice at the same time on a small
machine and a flood of requests gets a quick "busy" instead of piling up. Work reports
progress as notifications on the requesting connection. A request stops at its next
checkpoint when it is cancelled, when its client has gone (a broken connection or a failed
send: a client that only closed its sending side still gets the reply) or when its time is
up. A bad request gets an error reply; nothing a client sends can stop the server except
`shutdown` with the right token.

Until a connection has shown the token it is cheap and short-lived (see Limits): its lines
may be 64 KiB, it must authenticate within seconds, and one peer holds only a few such
connections (one more closes its oldest), so nobody without the token can take the slots or
the memory of those who have it.
"""

import errno
import itertools
import os
import queue
import select
import socket
import socketserver
import stat
import sys
import threading
import time
import traceback
from dataclasses import dataclass

from . import auth, protocol
from .protocol import RpcError

VERSION = 1
DEFAULT_QUEUE = 8
DEFAULT_TIME_LIMIT = 300.0  # s per request, from its arrival (stage 2 takes tens of seconds on 2 busy cores)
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


@dataclass(frozen=True)
class Limits:
    """What one connection may cost, before and after it has shown the token."""

    connections: int = 64  # open at once; more are answered "busy" and closed
    # of one address (all Unix-socket peers are one); one more closes the oldest. At least as many as local
    # clients may connect at once: at 8, twenty clients connecting together on busy cores closed each other
    # before their first line was read (a CI run, 2026-12-18)
    unauthenticated_per_peer: int = 32
    auth_timeout_s: float = 5.0  # from connecting to the first request with the right token
    idle_timeout_s: float = 300.0  # an authenticated connection that sends nothing for this long is closed
    unauthenticated_bytes: int = protocol.MAX_UNAUTHENTICATED_BYTES  # per line, until the token is shown
    request_bytes: int = protocol.MAX_REQUEST_BYTES  # per line, after


class Connection:
    """Writes to one client from several threads; remembers when the client has gone.

    Sends never block longer than `send_timeout`: the worker thread sends progress, and a
    client that stops reading must not stall everybody else's requests."""

    def __init__(self, sock, send_timeout=SEND_TIMEOUT_S):
        self.sock, self.send_timeout = sock, send_timeout
        self.lock = threading.Lock()
        self.alive = True

    def send(self, data):
        with self.lock:
            if not self.alive:
                return False
            view, deadline = memoryview(data), time.monotonic() + self.send_timeout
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


class Slots:
    """Connection slots: `total` open at once, of which one peer may hold `per_peer` that have
    not shown the token yet. A peer's next one closes its oldest such connection instead of
    being refused: on loopback every local user is the same peer, and idle connections must
    not lock out the one who has the token."""

    def __init__(self, total, per_peer):
        self.total, self.per_peer = total, per_peer
        self.lock = threading.Lock()
        self.open = set()
        self.unauthenticated = {}  # peer -> its sockets without the token, oldest first

    def take(self, peer, sock):
        """True when `sock` of `peer` may be served; False when every slot is taken."""
        with self.lock:
            waiting = self.unauthenticated.get(peer, [])
            if len(waiting) >= self.per_peer:
                self._close(peer, waiting[0])
            if len(self.open) >= self.total:
                return False
            self.open.add(sock)
            self.unauthenticated.setdefault(peer, []).append(sock)
            return True

    def authenticated(self, peer, sock):
        with self.lock:
            self._forget(peer, sock)

    def give_back(self, peer, sock):
        with self.lock:
            self.open.discard(sock)
            self._forget(peer, sock)

    def _close(self, peer, sock):
        """Free the slot now; the connection's own thread sees the end of the stream and leaves."""
        self.open.discard(sock)
        self._forget(peer, sock)
        try:
            sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass

    def _forget(self, peer, sock):
        waiting = self.unauthenticated.get(peer, [])
        if sock in waiting:
            waiting.remove(sock)
        if not waiting:
            self.unauthenticated.pop(peer, None)


class Closed(Exception):
    """The connection cannot go on: broken, too large or timed out (the client was told when it could be)."""


class Session:
    """One client connection as it is read: requests one after the other, each work request
    waited for while immediate ones are still answered."""

    def __init__(self, server, sock, peer):
        self.server, self.sock, self.peer = server, sock, peer
        self.limits = limits = server.limits
        self.connection = Connection(sock, send_timeout=limits.auth_timeout_s)
        self.reader = protocol.LineReader(sock, min(limits.unauthenticated_bytes, limits.request_bytes),
                                          limits.idle_timeout_s, deadline=time.monotonic() + limits.auth_timeout_s)
        self.authenticated = False

    def authenticate(self):
        """The client has shown the token: its lines may be large, it may wait, its slot is safe."""
        if self.authenticated:
            return
        self.authenticated = True
        self.reader.limit, self.reader.deadline = self.limits.request_bytes, None
        self.connection.send_timeout = SEND_TIMEOUT_S
        self.server.slots.authenticated(self.peer, self.sock)

    def serve(self):
        """Answer requests until the client leaves, breaks a limit or the server stops."""
        try:
            while self.connection.alive and not self.server.stopping.is_set():
                line = self.next_line()
                if line is None:
                    return
                job = self.server.dispatch(line, self)
                if job is not None and not self.wait(job):
                    return
        except Closed:
            return

    def next_line(self):
        """The next non-empty line, or None at the end of the stream. Raises Closed."""
        while True:
            try:
                line = self.reader.read_line()
            except protocol.MessageTooLarge as e:
                if not self.authenticated and auth.proves_token(self.server.token, self.reader.buffered()):
                    self.authenticate()  # a large first request that carries the token early: read on
                    continue
                self._close(*self._too_large(e))
            except TimeoutError:
                self._close(*self._timed_out())
            except OSError:
                raise Closed() from None
            if line is None or line.strip():
                return line

    def _too_large(self, error):
        if self.authenticated:
            return protocol.INVALID_REQUEST, str(error)
        return protocol.UNAUTHORIZED, ('no token in the first %d bytes: until a connection has shown the token its '
                                       'lines may not be longer (put "token" first)' % self.reader.limit)

    def _timed_out(self):
        if self.authenticated:
            return protocol.TIME_LIMIT, "nothing received for %g s" % self.limits.idle_timeout_s
        return protocol.UNAUTHORIZED, "no request with the right token within %g s" % self.limits.auth_timeout_s

    def _close(self, code, message):
        self.connection.send(protocol.error_line(None, code, message + "; closing the connection"))
        raise Closed()

    def wait(self, job):
        """Wait for `job`, answering immediate requests meanwhile, then send its reply. The end of
        the stream only means the client has sent everything (shutdown(SHUT_WR)): it still gets
        the reply. A broken connection cancels the job, and so does a failed send (Job.notify).
        Returns False when there is nothing more to read."""
        reading = True
        while not job.done.wait(WAIT_POLL_S):
            if not (reading and self.reader.pending(0)):
                continue
            try:
                line = self.next_line()
            except Closed:
                job.cancel("the client disconnected")
                raise
            if line is None:
                reading = False
            else:
                self.server.dispatch(line, self, busy_with=job)
        self.connection.send(job.reply)
        return reading


class Server:
    """The server logic, independent of the socket kind.

    `methods` maps a method name to fn(params, job) -> JSON-able result; `describe()` returns
    what `health` reports about the models."""

    def __init__(self, token, methods, describe=dict, queue_size=DEFAULT_QUEUE, time_limit=DEFAULT_TIME_LIMIT,
                 limits=Limits(), allow_remote=False, log=sys.stderr):
        self.token, self.methods, self.describe = token, dict(methods), describe
        self.time_limit, self.limits, self.allow_remote, self.log = time_limit, limits, allow_remote, log
        self.queue = queue.Queue(maxsize=queue_size)
        self.jobs = {}  # number -> Job, while queued or running
        self.jobs_lock = threading.Lock()
        self.numbers = itertools.count(1)
        self.started = time.monotonic()
        self.running = None
        self.socket_server = None
        self.address = None
        self.socket_file = None  # (device, inode) of the Unix socket this server made
        self.stopping = threading.Event()
        self.slots = Slots(limits.connections, limits.unauthenticated_per_peer)
        self.worker = threading.Thread(target=self._work, name="img2cad-worker", daemon=True)
        self.worker.start()

    # ---------------------------------------------------------------- sockets

    def listen_tcp(self, host="127.0.0.1", port=0):
        auth.check_bind_host(host, self.allow_remote)
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        server_class = type("TCPServer", (socketserver.ThreadingTCPServer,),
                            {"address_family": family, "allow_reuse_address": True, "daemon_threads": True,
                             "request_queue_size": self.limits.connections})
        self.socket_server = server_class((host, port), self._handler_class(), bind_and_activate=True)
        bound = self.socket_server.server_address
        self.address = "%s:%d" % (("[%s]" % bound[0]) if family == socket.AF_INET6 else bound[0], bound[1])
        return self.address

    def listen_unix(self, path):
        """Listen on the Unix socket `path`. Only a stale socket (nobody listening) is replaced;
        anything else there raises OSError naming it."""
        _remove_stale_socket(path)
        server_class = type("UnixServer", (socketserver.ThreadingUnixStreamServer,),
                            {"daemon_threads": True, "request_queue_size": self.limits.connections})
        old = os.umask(0o177)  # the socket file is the user's only
        try:
            self.socket_server = server_class(path, self._handler_class())
        finally:
            os.umask(old)
        self.address = "unix:" + path
        self.socket_file = _identity(path)
        return self.address

    def serve_forever(self):
        try:
            self.socket_server.serve_forever(poll_interval=0.2)
        finally:
            self.socket_server.server_close()
            if self.socket_file is not None and _identity(self.address[5:]) == self.socket_file:
                os.unlink(self.address[5:])  # still ours, not whatever replaced it meanwhile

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
        peer = peer[0] if isinstance(peer, tuple) else "unix"
        if not self.slots.take(peer, sock):
            Connection(sock, send_timeout=0).send(
                protocol.error_line(None, protocol.BUSY, "too many open connections; try again later"))
            return
        try:
            Session(self, sock, peer).serve()
        finally:
            self.slots.give_back(peer, sock)

    def dispatch(self, line, session, busy_with=None):
        """Answer one line of `session`. Returns the queued Job for a work method, else None."""
        connection = session.connection
        try:
            request = protocol.parse_request(line)
        except RpcError as e:
            connection.send(protocol.error_line((e.data or {}).get("id"), e.code, e.message))
            return None
        try:
            if not auth.token_matches(self.token, request.token):
                raise RpcError(protocol.UNAUTHORIZED, "missing token" if request.token is None else "wrong token")
            session.authenticate()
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
        if request.method == "shutdown":  # after the reply: the process may end as soon as the server stops
            self.shutdown()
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
        return {"stopping": True}  # dispatch stops the server once this reply is sent

    # ---------------------------------------------------------------- the queue and its worker

    def _submit(self, request, connection):
        limit = protocol.param(request.params, "time_limit", (int, float), default=self.time_limit,
                               low=min(0.1, self.time_limit), high=self.time_limit)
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


def _remove_stale_socket(path):
    """Remove the socket file of a server that died; OSError for a live one or anything not a socket."""
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return
    if not stat.S_ISSOCK(mode):
        raise OSError(errno.EEXIST, "it exists and is not a socket (left as it is)", path)
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.connect(path)
    except ConnectionRefusedError:
        os.unlink(path)  # nobody listens: stale
        return
    finally:
        probe.close()
    raise OSError(errno.EADDRINUSE, "another server is listening there", path)


def _identity(path):
    """(device, inode) of what is at `path`, or None."""
    try:
        info = os.lstat(path)
    except OSError:
        return None
    return info.st_dev, info.st_ino
