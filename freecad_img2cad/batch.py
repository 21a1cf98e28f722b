"""Headless conversion inside freecadcmd: programs -> DIR/<stem>.FCStd and DIR/<stem>.step.

Run as ``IMG2CAD_ARGS='["a.img2cad.json", "--out", "DIR"]' freecadcmd -c
"from freecad_img2cad import batch; batch.main()"``. Arguments travel in IMG2CAD_ARGS (a JSON
list of strings, or a shell-style string) because freecadcmd opens file arguments as
documents and rejects unknown options. Recompute progress goes to stdout, so the
machine-readable report is one JSON line per program on stderr or in --result FILE:
``{"program", "ok", "fcstd", "step", "pads", "pockets", "volume", "seconds"}`` or
``{"program", "ok": false, "error"}``. One failing program does not stop the others; each
output appears complete or not at all. Exit code: 0 all built, 1 any failure, 2 bad arguments.
"""

import argparse
import json
import os
import shlex
import shutil
import sys
import tempfile
import time
import traceback

import FreeCAD

from . import builder, commands, program

ARGS_VARIABLE = "IMG2CAD_ARGS"


class UsageError(Exception):
    """Bad command-line arguments (exit code 2)."""


def parse_args(argv):
    p = argparse.ArgumentParser(prog="freecad_img2cad.batch", description=__doc__.split("\n\n")[0])
    p.add_argument("programs", nargs="+", metavar="PROGRAM")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
    p.add_argument("--result", metavar="FILE", help="append the JSON result lines here instead of stderr")
    p.add_argument("--staging", metavar="DIR", help="scratch folder on the same file system as --out")
    try:
        return p.parse_args(argv)
    except SystemExit as e:  # argparse has printed its message
        raise UsageError("invalid arguments") from e


def args_from_environment():
    """The argument list from IMG2CAD_ARGS: a JSON list of strings, or shell-style words."""
    text = os.environ.get(ARGS_VARIABLE, "").strip()
    if not text:
        raise UsageError("%s is empty; set it to the arguments, e.g. '[\"a.img2cad.json\", \"--out\", \"DIR\"]'"
                         % ARGS_VARIABLE)
    if text.startswith("["):
        try:
            argv = json.loads(text)
        except ValueError as e:
            raise UsageError("%s is not a JSON list (%s)" % (ARGS_VARIABLE, e)) from None
        if not all(isinstance(a, str) for a in argv):
            raise UsageError("%s must be a JSON list of strings" % ARGS_VARIABLE)
        return argv
    try:
        return shlex.split(text)
    except ValueError as e:
        raise UsageError("%s: %s" % (ARGS_VARIABLE, e)) from None


def run(argv):
    """Convert every program named in `argv`; returns the exit code (never calls exit)."""
    try:
        args = parse_args(argv)
    except UsageError as e:
        print("error: %s" % e, file=sys.stderr)
        return 2
    out = os.path.abspath(args.out)
    try:
        os.makedirs(out, exist_ok=True)
        staging = args.staging or tempfile.mkdtemp(prefix=".img2cad-staging-", dir=out)
    except OSError as e:
        print("error: --out %s: cannot create (%s)" % (args.out, e.strerror or e), file=sys.stderr)
        return 2
    report = Report(args.result)
    try:
        claimed = {}
        for path in args.programs:
            report.add(convert_one(path, out, staging, claimed))
    finally:
        report.close()
        if not args.staging:
            shutil.rmtree(staging, ignore_errors=True)
    return 1 if report.failures else 0


def convert_one(path, out, staging, claimed):
    """Build one program and write its FCStd and STEP; returns its result record."""
    stem = program.stem(path)
    if stem in claimed:
        return failure(path, "same output name %r as %s; rename one of them" % (stem, claimed[stem]))
    claimed[stem] = path
    started = time.monotonic()
    doc = None
    try:
        prog = program.load(path)
        doc = FreeCAD.newDocument(stem, stem)
        model = commands.build_program(doc, prog, progress=_print_progress)
        summary = summarize(doc, model)
        fcstd, step = [os.path.join(out, stem + ext) for ext in (".FCStd", ".step")]
        write_outputs(doc, model, staging, fcstd, step)
    except commands.USER_ERRORS as e:
        return failure(path, e)
    except Exception as e:  # a builder bug: report it for this program, keep going
        traceback.print_exc()
        return failure(path, "internal error: %s: %s" % (type(e).__name__, e))
    finally:
        if doc is not None:
            FreeCAD.closeDocument(doc.Name)
    return dict({"program": path, "ok": True, "fcstd": fcstd, "step": step,
                 "seconds": round(time.monotonic() - started, 3)}, **summary)


def failure(path, error):
    return {"program": path, "ok": False, "error": commands.failure_text(path, error)}


def summarize(doc, model):
    """Feature counts and the fused volume, for the report and for checking the result."""
    types = [o.TypeId for o in doc.Objects]
    return {
        "pads": types.count("PartDesign::Pad"),
        "pockets": types.count("PartDesign::Pocket"),
        "bodies": len(model.bodies),
        "volume": round(builder.fused_shape(model).Volume, 6),
    }


def write_outputs(doc, model, staging, fcstd, step):
    """Write both files in `staging`, then move them into place: both appear or neither does.

    The FCStd is saved under its final name (saveAs renames the document after the file)."""
    work = tempfile.mkdtemp(prefix="doc-", dir=staging)
    try:
        staged_fcstd = os.path.join(work, os.path.basename(fcstd))
        staged_step = os.path.join(work, os.path.basename(step))
        doc.saveAs(staged_fcstd)
        builder.export_step(model, staged_step)
        os.replace(staged_step, step)
        try:
            os.replace(staged_fcstd, fcstd)
        except OSError:
            os.unlink(step)
            raise
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _print_progress(fraction, message):
    print("progress: %3.0f%% %s" % (100 * fraction, message))


class Report:
    """One JSON line per program, flushed at once so a crash keeps the lines written so far."""

    def __init__(self, path):
        self.stream = open(path, "a", encoding="utf-8") if path else sys.stderr
        self.failures = 0

    def add(self, record):
        self.failures += not record["ok"]
        self.stream.write(json.dumps(record) + "\n")
        self.stream.flush()

    def close(self):
        if self.stream is not sys.stderr:
            self.stream.close()


def main():
    """freecadcmd entry point: run with IMG2CAD_ARGS and leave with os._exit, because
    freecadcmd reports exit code 0 for an uncaught exception."""
    try:
        code = run(args_from_environment())
    except UsageError as e:
        print("error: %s" % e, file=sys.stderr)
        code = 2
    except BaseException:
        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
