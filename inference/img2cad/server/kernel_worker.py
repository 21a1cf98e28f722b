"""CAD builds in a warm child process that can be killed.

OCCT can hang or crash on degenerate geometry, so the server never builds in its own
process. Starting a fresh interpreter per build (img2cad.sandbox) costs seconds of imports;
this child imports CadQuery once and serves builds one after another. When a build runs past
its time limit or its request is cancelled, the child is killed and a new one started. It
dies with the server, even one killed outright (see clitools.child_options).
"""

import collections
import io
import os
import queue
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from multiprocessing.connection import Connection

from freecad_img2cad import program

from ..clitools import child_options, kill_group
from .protocol import BAD_INPUT, TIME_LIMIT, RpcError

POLL_S = 0.05


class KernelWorker:
    """The parent's side. Builds can be queued (`submit`) while the caller goes on, e.g.
    sampling the next candidate, and their replies `collect`ed in the same order; the child
    builds them one after another."""

    def __init__(self):
        self._process = self._to_child = self._from_child = None
        self._pending = collections.deque()  # requests sent to the child and not yet answered

    @property
    def pending(self):
        return len(self._pending)

    def start(self):
        """Start the child now (it imports CadQuery while the caller goes on)."""
        if self._process is None or self._process.poll() is not None:
            self.stop()
            self._process = subprocess.Popen([sys.executable, "-m", "img2cad.server.kernel_worker"],
                                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, **child_options())
            self._to_child = Connection(os.dup(self._process.stdin.fileno()), readable=False)
            self._from_child = Connection(os.dup(self._process.stdout.fileno()), writable=False)
            self._process.stdin.close()
            self._process.stdout.close()

    def build(self, request, deadline, check):
        """Run one build request (see `build_outputs`) and return its outputs; `check()` is
        called while waiting and raises to cancel. Raises RpcError(BAD_INPUT) for a program
        that cannot be built."""
        self.submit(request)
        return self.collect(deadline, check)

    def submit(self, request):
        """Queue one build request in the child."""
        self.start()
        self._to_child.send(request)
        self._pending.append(request)

    def collect(self, deadline, check):
        """The outputs of the oldest submitted build, as `build` returns them. When the child
        crashes on it, the builds queued behind it go to a fresh child; when the wait ends any
        other way (cancel, time limit) the child is killed and the queue dropped."""
        request = self._pending[0]
        name = request.get("stem", "the program")
        try:
            while not self._from_child.poll(POLL_S):
                if self._process.poll() is not None:
                    raise EOFError()
                if time.monotonic() > deadline:
                    raise RpcError(TIME_LIMIT, "the CAD build did not finish in time and was stopped")
                check()
            status, payload = self._from_child.recv()
        except (EOFError, OSError):
            code = self._process.poll()
            self._pending.popleft()
            self._restart()
            raise RpcError(BAD_INPUT, "the CAD kernel crashed%s building %s"
                           % ("" if code is None else " (exit code %s)" % code, name)) from None
        except BaseException:
            self.stop()  # the child may still be busy with this build: start afresh next time
            raise
        self._pending.popleft()
        if status != "ok":
            raise RpcError(BAD_INPUT, payload)
        return payload

    def _restart(self):
        queued = list(self._pending)
        self.stop()
        for request in queued:
            self.submit(request)

    def stop(self):
        if self._process is not None:
            if self._process.poll() is None:
                kill_group(self._process)
            self._to_child.close()
            self._from_child.close()
        self._process = self._to_child = self._from_child = None
        self._pending.clear()


def _serve():
    """The child: requests on stdin, replies on the original stdout; anything the libraries
    print goes to stderr instead, so it cannot corrupt a reply. A thread reads the requests
    as they come, so a parent queueing a large request never waits on a child that is itself
    waiting to send a large reply."""
    requests = Connection(os.dup(0), writable=False)
    replies = Connection(os.dup(1), readable=False)
    os.dup2(2, 1)
    from .. import kernel, meshes, render  # noqa: F401  (imported now, so the first build is warm)
    from . import overlay  # noqa: F401
    queued = queue.Queue()
    threading.Thread(target=_read_requests, args=(requests, queued), daemon=True).start()
    while True:
        request = queued.get()
        if request is None:
            return
        try:
            replies.send(("ok", build_outputs(request)))
        except program.ProgramError as e:
            replies.send(("error", str(e)))
        except Exception as e:  # OCCT and VTK errors become one line for the user
            replies.send(("error", "%s: %s" % (type(e).__name__, e)))


def _read_requests(requests, queued):
    try:
        while True:
            queued.put(requests.recv())
    except (EOFError, OSError):
        queued.put(None)


def build_outputs(request):
    """Build request["program"] (a program dict) and return its summary plus the requested
    file contents: "stl" (bytes), "step" (text), "thumbnail" (PNG bytes), "overlay" (PNG bytes
    of the model drawn over request["photo"], an RGB array, from the fit's camera or else one
    estimated from request["mask"], described in "camera")."""
    from .. import kernel, meshes, render
    from . import overlay

    prog = program.from_dict(request["program"])
    built = kernel.build(prog)
    part_mesh = meshes.tessellate(built)
    outputs = {"parts": len(prog.parts), "solids": built.n_solids, "volume": built.volume,
               "watertight": bool(part_mesh.mesh.is_watertight), "warnings": list(built.warnings)}
    formats = request.get("formats", ())
    work = tempfile.mkdtemp(prefix="img2cad-kernel-")
    try:
        if "stl" in formats:
            outputs["stl"] = _written(lambda path: meshes.write_stl(part_mesh, path), work, "model.stl")
        if "step" in formats:
            step = _written(lambda path: meshes.write_step(built, path, request.get("stem", "model")), work, "model.step")
            outputs["step"] = step.decode("utf-8", "replace")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if "thumbnail" in formats:
        outputs["thumbnail"] = _png(render.render_image(part_mesh, tuple(request.get("thumbnail_size", (256, 192)))))
    if "overlay" in formats and request.get("photo") is not None:
        picture, view = overlay.picture(request["photo"], request["mask"], part_mesh, prog.metadata.get("fit"))
        outputs["overlay"] = _png(picture)
        if view is not None:
            outputs["camera"] = {"azimuth_deg": view.azimuth, "elevation_deg": view.elevation, "fov_deg": view.fov,
                                 "mask_iou": round(view.iou, 4)}
    return outputs


def _written(write, folder, name):
    path = os.path.join(folder, name)
    write(path)
    with open(path, "rb") as f:
        return f.read()


def _png(image):
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG")
    return buffer.getvalue()


if __name__ == "__main__":
    _serve()
