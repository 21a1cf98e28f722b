"""Builds of untrusted programs in a child process with a time limit.

OCCT can hang (it spins forever on some degenerate input) or crash the
interpreter, so the parent never builds. A `Worker` keeps one warm child
(`python -m img2cad.sandbox`, its imports paid once) that takes requests one
line at a time; the parent kills it when a build runs out of time or dies, and
starts a fresh one for the next request. The child writes every output into a
staging folder inside the target folder plus a reply file; the parent moves the
outputs into place only when the whole build worked. The child dies with the parent (see
clitools.child_options), and an interrupted build (Ctrl-C, SIGTERM) kills it and removes the
staging folder.
"""

import json
import os
import selectors
import shutil
import signal
import subprocess
import sys
import tempfile
import time

from freecad_img2cad import program

from .clitools import child_options, kill_group

FORMATS = ("stl", "step", "obj", "glb", "png")
REPLY = "reply.json"
START_TIMEOUT = 180.0  # seconds for a child to import CadQuery and say it is ready


class BuildError(program.ProgramError):
    """A sandboxed build failed; `path` names the place in the program when known."""


class Worker:
    """One warm sandbox child, restarted after a timeout or a crash. Use as a context manager."""

    def __init__(self, command=None):
        self.command = command or [sys.executable, "-m", "img2cad.sandbox"]
        self.child = None
        self.log = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        if self.child is not None:
            self._kill()

    def build_files(self, prog, formats, directory, stem, timeout):
        """Build `prog` and write DIRECTORY/STEM.<format> for each format.

        Returns the child's summary (parts, solids, volume, watertight, triangles,
        warnings, files). On any failure nothing is left in `directory`. The
        time limit covers the build, not the child's start-up.
        """
        staging = tempfile.mkdtemp(prefix=".img2cad-build-", dir=directory)
        try:
            if self.child is None:
                self._start()
            request = {"program": program.to_dict(prog), "formats": list(formats), "directory": staging, "stem": stem}
            self.child.stdin.write((json.dumps(request) + "\n").encode("utf-8"))
            self.child.stdin.flush()
            self._wait_line(timeout, "build timed out after %g s and was killed" % timeout)
            reply = _read_reply(os.path.join(staging, REPLY))
            if not reply["ok"]:
                raise BuildError(reply["path"], reply["reason"])
            _move_into_place(staging, directory, reply["summary"]["files"])
            return reply["summary"]
        except BrokenPipeError:
            self._died()
        except BaseException as e:
            if not isinstance(e, BuildError) and self.child is not None:
                self._kill()  # interrupted mid-request: the child's state is unknown
            raise
        finally:
            shutil.rmtree(staging, ignore_errors=True)

    def _start(self):
        self.log = tempfile.TemporaryFile()
        self.child = subprocess.Popen(self.command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.log,
                                      **child_options())
        self._wait_line(START_TIMEOUT, "the build process did not start within %g s" % START_TIMEOUT)

    def _wait_line(self, timeout, timeout_message):
        """Wait for the child's next line on stdout ("ready" or "done")."""
        deadline = time.monotonic() + timeout
        fd = self.child.stdout.fileno()
        with selectors.DefaultSelector() as sel:
            sel.register(fd, selectors.EVENT_READ)
            line = b""
            while not line.endswith(b"\n"):
                left = deadline - time.monotonic()
                if left <= 0 or not sel.select(left):
                    self._kill()
                    raise BuildError("", timeout_message)
                chunk = os.read(fd, 4096)
                if not chunk:
                    self._died()
                line += chunk

    def _died(self):
        """The child is gone: raise the reason (signal or exit code)."""
        code = self.child.wait()
        self.log.seek(0)
        last = self.log.read().decode("utf-8", "replace").strip().splitlines()[-1:] or ["no message"]
        self._kill()
        if code < 0:
            raise BuildError("", "build crashed with signal %d (%s)" % (-code, signal.Signals(-code).name))
        raise BuildError("", "build process exited with code %d: %s" % (code, last[0]))

    def _kill(self):
        kill_group(self.child)
        for stream in (self.child.stdin, self.child.stdout):
            try:
                stream.close()
            except OSError:
                pass
        self.log.close()
        self.child = self.log = None


def build_files(prog, formats, directory, stem, timeout, command=None):
    """One build in a fresh child (see Worker.build_files); `command` replaces the child's command line."""
    with Worker(command) as worker:
        return worker.build_files(prog, formats, directory, stem, timeout)


def check_formats(formats):
    """Raise BuildError unless `formats` is a non-empty list of known output formats."""
    unknown = [f for f in formats if f not in FORMATS]
    if not formats or unknown:
        raise BuildError("formats", "%s (choose from %s)" % (
            "unknown format %r" % unknown[0] if unknown else "no format given", ", ".join(FORMATS)))


def write_outputs(prog, formats, directory, stem):
    """Build in this process and write DIRECTORY/STEM.<format>; the child's job."""
    from . import kernel, meshes, render

    check_formats(formats)
    built = kernel.build(prog)
    part_mesh = meshes.tessellate(built)
    writers = {
        "stl": lambda path: meshes.write_stl(part_mesh, path),
        "step": lambda path: meshes.write_step(built, path, stem),
        "obj": lambda path: meshes.write_obj(part_mesh, path),
        "glb": lambda path: meshes.write_glb(part_mesh, path),
        "png": lambda path: render.render_png(part_mesh, path),
    }
    files = []
    for fmt in formats:
        name = "%s.%s" % (stem, fmt)
        writers[fmt](os.path.join(directory, name))
        files.append(name)
    return {
        "parts": len(prog.parts),
        "solids": built.n_solids,
        "volume": built.volume,
        "watertight": bool(part_mesh.mesh.is_watertight),
        "triangles": int(len(part_mesh.mesh.faces)),
        "warnings": list(built.warnings),
        "files": files,
    }


def _read_reply(path):
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except (OSError, ValueError) as e:
        raise BuildError("", "build process gave no reply (%s)" % e) from None


def _move_into_place(staging, directory, names):
    moved = []
    try:
        for name in names:
            os.replace(os.path.join(staging, name), os.path.join(directory, name))
            moved.append(name)
    except OSError as e:
        for name in moved:
            os.unlink(os.path.join(directory, name))
        raise BuildError("", "could not move %s into %s (%s)" % (name, directory, e.strerror or e)) from None


def _child_main():
    """Say "ready", then for each request line build, write the outputs and `reply.json`, say "done"."""
    from . import kernel, meshes, render  # noqa: F401  (imported once, while the parent waits for "ready")

    print("ready", flush=True)
    for line in sys.stdin:
        request = json.loads(line)
        directory = request["directory"]
        try:
            prog = program.from_dict(request["program"])
            reply = {"ok": True, "summary": write_outputs(prog, request["formats"], directory, request["stem"])}
        except program.ProgramError as e:
            reply = {"ok": False, "path": e.path, "reason": e.reason}
        except Exception as e:  # OCCT, VTK and file errors alike end up as one line for the user
            reply = {"ok": False, "path": "", "reason": "%s: %s" % (type(e).__name__, e)}
        with open(os.path.join(directory, REPLY), "w", encoding="utf-8") as f:
            json.dump(reply, f)
        print("done", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(_child_main())
