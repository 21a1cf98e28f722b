"""`img2cad fcstd PROGRAM… --out DIR`: build programs as PartDesign trees through FreeCADCmd.

Programs are validated here first, so a malformed file fails in milliseconds with the field
that is wrong; the valid ones go to one freecadcmd run of `freecad_img2cad.batch`. Its exit
code is not trusted (freecadcmd returns 0 after an uncaught exception): a program counts as
built only when the batch wrote an ok result line for it and both files are really there.
FreeCADCmd dies with this command (see clitools.child_options): on a time-out, Ctrl-C or
SIGTERM its whole process group is killed and the staging folder removed.
"""

import json
import os
import shutil
import subprocess
import sys
import tempfile

import freecad_img2cad
from freecad_img2cad import files

from .clitools import child_options, kill_group, load_programs, wait_child

# Where freecad_img2cad lives; freecadcmd imports it from here and then forgets the folder,
# so FreeCAD's Python never sees anything else that may sit beside it (a venv's site-packages).
PACKAGE_PARENT = os.path.dirname(os.path.dirname(os.path.abspath(freecad_img2cad.__file__)))
BOOTSTRAP = ("import sys; sys.path.insert(0, %r); from freecad_img2cad import batch; "
             "sys.path.remove(%r); batch.main()")
LOG_TAIL_LINES = 5


def main(args):
    exe = find_freecadcmd(args.freecadcmd)
    if exe is None:
        print("error: FreeCADCmd not found (looked for %s); install FreeCAD or pass --freecadcmd EXE"
              % (args.freecadcmd or "freecadcmd, FreeCADCmd on PATH"), file=sys.stderr)
        return 2
    valid = [path for path, _ in load_programs(args.programs)]
    failed = len(args.programs) - len(valid)
    if valid:
        try:
            results, problem = run_batch(exe, valid, args.out, args.timeout)
        except OSError as e:  # --out cannot be created or written
            print("error: --out %s: %s" % (args.out, e.strerror or e), file=sys.stderr)
            return 1
        if problem and all(os.path.abspath(p) in results for p in valid):
            print("error: %s" % problem, file=sys.stderr)  # no per-program line will say it
            failed += 1
        for path in valid:
            error = check_result(path, results.get(os.path.abspath(path)), problem)
            if error:
                print("error: %s" % error, file=sys.stderr)
                failed += 1
            else:
                print(describe(path, results[os.path.abspath(path)]))
    return 1 if failed else 0


def find_freecadcmd(explicit):
    if explicit:
        return shutil.which(explicit) or (explicit if os.access(explicit, os.X_OK) else None)
    return shutil.which("freecadcmd") or shutil.which("FreeCADCmd")


def run_batch(exe, programs, out, timeout):
    """One freecadcmd run over `programs`; returns ({abs program path: result}, problem or None)."""
    out = os.path.abspath(out)
    os.makedirs(out, exist_ok=True)
    staging = tempfile.mkdtemp(prefix=".img2cad-fcstd-", dir=out)
    own_home = None
    env = dict(os.environ)
    if not env.get("FREECAD_USER_HOME"):
        # A scratch user folder: no add-ons or settings of the user's leak into the build.
        own_home = env["FREECAD_USER_HOME"] = tempfile.mkdtemp(prefix="img2cad-fchome-")
    result_file = os.path.join(staging, "results.jsonl")
    env["IMG2CAD_ARGS"] = json.dumps([os.path.abspath(p) for p in programs]
                                     + ["--out", out, "--staging", staging, "--result", result_file])
    try:
        code, log = _run(exe, env, timeout)
        results = _read_results(result_file)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        if own_home:
            shutil.rmtree(own_home, ignore_errors=True)
    if code is None:
        return results, "FreeCADCmd did not finish within %g s and was stopped" % timeout
    if code != 0 and all(r.get("ok") for r in results.values()):
        return results, "FreeCADCmd exited with code %d: %s" % (code, log or "no message")
    missing = [p for p in programs if os.path.abspath(p) not in results]
    if missing:
        return results, "FreeCADCmd exited with code %d before reporting %d program(s): %s" % (
            code, len(missing), log or "no message")
    return results, None


def _run(exe, env, timeout):
    """Run the batch; returns (exit code or None on timeout, last lines of its stderr)."""
    code_text = BOOTSTRAP % (PACKAGE_PARENT, PACKAGE_PARENT)
    with tempfile.TemporaryFile() as err:
        try:
            proc = subprocess.Popen([exe, "-c", code_text], env=env, stdin=subprocess.DEVNULL,
                                    stdout=subprocess.DEVNULL, stderr=err, **child_options())
        except OSError as e:
            return -1, "cannot start %s (%s)" % (exe, e.strerror or e)
        try:
            code = wait_child(proc, timeout)
        except subprocess.TimeoutExpired:
            code = None
        finally:
            if proc.returncode is None:  # timed out, or Ctrl-C / SIGTERM: it must not go on without us
                kill_group(proc)
        err.seek(0)
        lines = [ln for ln in err.read().decode("utf-8", "replace").splitlines() if ln.strip()]
    return code, " | ".join(lines[-LOG_TAIL_LINES:])


def _read_results(path):
    results = {}
    try:
        with open(path, encoding="utf-8") as f:
            for line in f:
                try:
                    record = json.loads(line)
                except ValueError:
                    continue  # a line cut short by a crash
                if isinstance(record, dict) and isinstance(record.get("program"), str):
                    results[os.path.abspath(record["program"])] = record
    except FileNotFoundError:
        pass
    return results


def check_result(path, record, problem):
    """None if `path` was really built, else the one-line reason it was not."""
    if record is None:
        return "%s: not built (%s)" % (path, problem or "FreeCADCmd gave no result")
    if not record.get("ok"):
        return record.get("error") or "%s: failed without a message" % path
    fcstd, step = record.get("fcstd"), record.get("step")
    if not (isinstance(fcstd, str) and files.is_fcstd(fcstd)):
        return "%s: FreeCADCmd reported success but %s is missing or not an FCStd archive" % (path, fcstd)
    if not (isinstance(step, str) and files.is_step(step)):
        return "%s: FreeCADCmd reported success but %s is missing or not a STEP file" % (path, step)
    return None


def describe(path, record):
    return "%s -> %s, %s (%d bodies, %d pads, %d pockets, %.6g mm^3, %.2f s)" % (
        path, record["fcstd"], record["step"], record.get("bodies", 0), record.get("pads", 0),
        record.get("pockets", 0), record.get("volume", 0.0), record.get("seconds", 0.0))
