"""Builds of untrusted programs in a child process with a time limit.

OCCT can hang (it spins forever on some degenerate input) or crash the
interpreter, so the parent never builds: it starts `python -m img2cad.sandbox`,
sends the request on stdin, and kills the child when the time is up. The child
writes every output into a staging folder inside the target folder plus a reply
file; the parent moves the outputs into place only when the whole build worked.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile

from freecad_img2cad import program

FORMATS = ("stl", "step", "obj", "glb", "png")
REPLY = "reply.json"


class BuildError(program.ProgramError):
    """A sandboxed build failed; `path` names the place in the program when known."""


def build_files(prog, formats, directory, stem, timeout, command=None):
    """Build `prog` in a child and write DIRECTORY/STEM.<format> for each format.

    Returns the child's summary (parts, solids, volume, watertight, triangles,
    warnings, files). On any failure nothing is left in `directory`.
    `command` replaces the child's command line (default: this interpreter).
    """
    staging = tempfile.mkdtemp(prefix=".img2cad-build-", dir=directory)
    try:
        request = {"program": program.to_dict(prog), "formats": list(formats), "directory": staging, "stem": stem}
        _run_child(command or [sys.executable, "-m", "img2cad.sandbox"], json.dumps(request), timeout)
        reply = _read_reply(os.path.join(staging, REPLY))
        if not reply["ok"]:
            raise BuildError(reply["path"], reply["reason"])
        _move_into_place(staging, directory, reply["summary"]["files"])
        return reply["summary"]
    finally:
        shutil.rmtree(staging, ignore_errors=True)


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


def _run_child(command, request, timeout):
    child = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             start_new_session=True)
    try:
        _, err = child.communicate(request.encode("utf-8"), timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(child.pid, signal.SIGKILL)  # its own session: nothing else is in the group
        child.communicate()
        raise BuildError("", "build timed out after %g s and was killed" % timeout) from None
    except BaseException:
        os.killpg(child.pid, signal.SIGKILL)
        child.communicate()
        raise
    if child.returncode < 0:
        sig = -child.returncode
        raise BuildError("", "build crashed with signal %d (%s)" % (sig, signal.Signals(sig).name))
    if child.returncode not in (0, 1):
        last = err.decode("utf-8", "replace").strip().splitlines()[-1:] or ["no message"]
        raise BuildError("", "build process exited with code %d: %s" % (child.returncode, last[0]))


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
    """Read a request on stdin, build, write the outputs and `reply.json` in its folder."""
    request = json.loads(sys.stdin.read())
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
    return 0 if reply["ok"] else 1


if __name__ == "__main__":
    sys.exit(_child_main())
