"""What every `img2cad` subcommand does the same way: read the programs a user names, report
bad inputs in one line on stderr, create the output folder, start children that die with the
command, show a progress line, and (with --ray) farm tasks out to a Ray cluster."""

import ctypes
import logging
import os
import select
import shlex
import signal
import socket
import subprocess
import sys
import time

from freecad_img2cad import program


def load_programs(paths):
    """[(path, Program)] of the inputs that load; one `error:` line per one that does not."""
    loaded = []
    for path in paths:
        try:
            loaded.append((path, program.load(path)))
        except program.ProgramError as e:
            print("error: %s" % e, file=sys.stderr)
    return loaded


def make_output_dir(path):
    """Create the output folder; False (and a one-line error) when that is impossible."""
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as e:
        print("error: %s: cannot create the output folder (%s)" % (path, e.strerror or e), file=sys.stderr)
        return False
    return True


def command_line(words, args, options, flags=()):
    """The command `words` with each of `options` spelled out from `args` (defaults included, a
    list option repeated, None left out) and each set flag: what training records, so a run can
    be repeated exactly whoever started it (a shell, torchrun, a test)."""
    words = list(words)
    for name in options:
        value = getattr(args, name)
        for item in value if isinstance(value, list) else [value]:
            if item is not None:
                words += ["--" + name.replace("_", "-"), str(item)]
    words += ["--" + name.replace("_", "-") for name in flags if getattr(args, name)]
    return " ".join(shlex.quote(w) for w in words)


# ----------------------------------------------------------------------------- children

PR_SET_PDEATHSIG = 1
# Looked up now, in the parent: the child between fork and exec must not load anything.
_PRCTL = getattr(ctypes.CDLL(None, use_errno=True), "prctl", None) if sys.platform.startswith("linux") else None


def child_options():
    """Popen keyword arguments for a child that must not outlive this process: its own session,
    so the whole group can be killed at once, and (Linux) SIGKILL from the kernel when the thread
    that started it ends, which covers this process being killed outright. Every caller starts
    its children from the main thread or from the server's worker thread, which lives as long as
    the server."""
    if _PRCTL is None:
        return {"start_new_session": True}
    parent, sigkill = os.getpid(), ctypes.c_ulong(signal.SIGKILL)

    def die_with_parent():
        _PRCTL(PR_SET_PDEATHSIG, sigkill)
        if os.getppid() != parent:  # the parent died before the death signal was armed
            os._exit(1)

    return {"start_new_session": True, "preexec_fn": die_with_parent}


def kill_group(process):
    """SIGKILL `process` and everything it started in its session (see child_options), then reap it."""
    try:
        os.killpg(process.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    process.wait()


def wait_child(process, timeout):
    """`process.wait(timeout)` that a stop signal cannot wedge. Popen.wait polls with its internal
    lock taken, and a SIGTERM or Ctrl-C raised in the main thread just after the lock is taken
    leaves it taken for good, so the `finally` that kills and reaps the child then hangs (seen
    in CI). Waiting on a pidfd holds no lock while it waits."""
    if process.returncode is not None or not hasattr(os, "pidfd_open"):
        return process.wait(timeout)
    try:
        pidfd = os.pidfd_open(process.pid)
    except ProcessLookupError:  # already reaped
        return process.wait()
    try:
        if not select.select([pidfd], [], [], timeout)[0]:
            raise subprocess.TimeoutExpired(process.args, timeout)
    finally:
        os.close(pidfd)
    return process.wait()


class Progress:
    """A progress bar on stderr: redrawn in place on a terminal, a line every 10 % otherwise."""

    WIDTH = 30

    def __init__(self, total, done, unit="samples"):
        self.total, self.done, self.skipped = total, done, done
        self.unit = unit
        self.start = time.monotonic()
        self.tty = sys.stderr.isatty()
        self.last_decile = -1
        self._draw()

    def step(self):
        self.done += 1
        self._draw()

    def _draw(self):
        made = self.done - self.skipped
        elapsed = time.monotonic() - self.start
        rate = made / elapsed if elapsed > 0 and made else 0.0
        left = (self.total - self.done) / rate if rate else float("nan")
        filled = int(self.WIDTH * self.done / self.total) if self.total else self.WIDTH
        line = "[%s%s] %d/%d  %.2f %s/s  ETA %s%s" % (
            "#" * filled, "." * (self.WIDTH - filled), self.done, self.total, rate, self.unit,
            "--" if left != left else "%d:%02d" % divmod(int(left), 60),
            "  (%d already there)" % self.skipped if self.skipped else "")
        decile = self.done * 10 // self.total if self.total else 10
        if self.tty:
            print("\r" + line, end="", file=sys.stderr, flush=True)
        elif decile != self.last_decile or self.done == self.total:
            self.last_decile = decile
            print(line, file=sys.stderr, flush=True)

    def finish(self):
        if self.tty:
            print(file=sys.stderr)


# ----------------------------------------------------------------------------- Ray

RAY_PIN = "ray==2.61.0"  # as in requirements.lock


class ClusterError(RuntimeError):
    """--ray ADDRESS is unusable: ray is not installed or no cluster answers there."""


def ray_unordered(address, function, tasks):
    """Run function(argument) for every (key, argument) of `tasks` as a Ray remote task on the
    cluster at `address` (`ray start --head` prints it); yield (key, value, error) in completion
    order, error a one-line string when the task's worker died or it raised (value is then None).

    Ray is imported here only. At most two tasks per cluster CPU are in flight, so a long task
    list never sits whole in the object store. `function` must be importable on every node (the
    same img2cad installed there); its arguments and results travel through Ray, not the disk."""
    try:
        import ray
    except ImportError:
        raise ClusterError("--ray needs the ray package (.venv/bin/pip install %s, or scripts/setup.sh)" % RAY_PIN) from None
    _check_reachable(address)
    try:
        ray.init(address=address, logging_level=logging.WARNING, log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise ClusterError("--ray %s: no Ray cluster to join (%s)" % (address, str(e).splitlines()[0] if str(e) else type(e).__name__)) from None
    try:
        remote = ray.remote(function)
        limit = max(2, 2 * int(ray.cluster_resources().get("CPU", 1)))
        pending, queue = {}, iter(tasks)

        def submit():
            for key, argument in queue:
                pending[remote.remote(argument)] = key
                if len(pending) >= limit:
                    return

        submit()
        while pending:
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            key = pending.pop(ref)
            try:
                value, error = ray.get(ref), None
            except ray.exceptions.RayError as e:
                value, error = None, "the Ray task failed (%s)" % (str(e).strip().splitlines() or [type(e).__name__])[-1]
            del ref
            yield key, value, error
            submit()
    finally:
        ray.shutdown()


def _check_reachable(address, timeout=10.0):
    """Fail fast on a HOST:PORT where nothing listens (ray.init would retry for minutes)."""
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or "://" in address:
        return  # "auto", ray://…: left to Ray
    try:
        socket.create_connection((host.strip("[]") or "127.0.0.1", int(port)), timeout=timeout).close()
    except OSError as e:
        raise ClusterError("--ray %s: no Ray cluster to join (nothing answers there: %s)"
                           % (address, e.strerror or e)) from None
