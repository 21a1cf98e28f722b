"""Headless conversion inside freecadcmd: programs or photos -> DIR/<stem>.FCStd and
DIR/<stem>.step (and, for a photo, the predicted DIR/<stem>.img2cad.json).

Run as ``IMG2CAD_ARGS='["a.img2cad.json", "photo.jpg", "--out", "DIR", "--csv", "DIR/report.csv"]'
freecadcmd -c "from freecad_img2cad import batch; batch.main()"``. Photos are sent to the
inference server (--server, else the running one, else one started with --python); --resume
skips inputs whose FCStd exists. Arguments travel in IMG2CAD_ARGS (a JSON
list of strings, or a shell-style string) because freecadcmd opens file arguments as
documents and rejects unknown options. Recompute progress goes to stdout, so the
machine-readable report is one JSON line per program on stderr or in --result FILE:
``{"program", "ok", "fcstd", "step", "pads", "pockets", "volume", "seconds"}`` or
``{"program", "ok": false, "error"}``. One failing program does not stop the others; each
output appears complete or not at all. Exit code: 0 all built, 1 any failure, 2 bad arguments.
"""

import argparse
import csv
import io
import json
import os
import shlex
import shutil
import sys
import tempfile
import time
import traceback

import FreeCAD

from . import builder, client, commands, files, program

ARGS_VARIABLE = "IMG2CAD_ARGS"
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".webp", ".bmp", ".tif", ".tiff")
CSV_COLUMNS = ("input", "status", "seconds", "bodies", "fcstd", "step", "program_file", "error")


class UsageError(Exception):
    """Bad command-line arguments (exit code 2)."""


def parse_args(argv):
    p = argparse.ArgumentParser(prog="freecad_img2cad.batch", description=__doc__.split("\n\n")[0])
    p.add_argument("programs", nargs="+", metavar="PROGRAM")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
    p.add_argument("--result", metavar="FILE", help="append the JSON result lines here instead of stderr")
    p.add_argument("--staging", metavar="DIR", help="scratch folder on the same file system as --out")
    p.add_argument("--csv", metavar="FILE", help="also write a CSV report (status, time, bodies, error per input)")
    p.add_argument("--resume", action="store_true", help="skip inputs whose FCStd is already in --out")
    p.add_argument("--category", default="auto", help="for photos: auto, chair, table or storagefurniture")
    p.add_argument("--known-dimension", metavar="TEXT", help='for photos: real size, e.g. "seat height 450 mm"')
    p.add_argument("--fit", default="fast", choices=("off", "fast", "full"),
                   help="for photos: fit the candidates to the photo's object mask and keep the best (default fast)")
    p.add_argument("--server", metavar="ADDRESS", help="inference server for photos (default: the running one)")
    p.add_argument("--token-file", metavar="PATH", help="token file of --server")
    p.add_argument("--python", metavar="EXE", help="Python of the Img2CAD venv, to start a server when none runs")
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
    report = Report(args.result, args.csv)
    predictor = Predictor(args)
    try:
        claimed = {}
        for number, path in enumerate(args.programs, 1):
            print("[%d/%d] %s" % (number, len(args.programs), path), flush=True)
            report.add(convert_one(path, out, staging, claimed, predictor, args.resume))
    finally:
        predictor.close()
        report.close()
        if not args.staging:
            shutil.rmtree(staging, ignore_errors=True)
    return 1 if report.failures else 0


def is_image(path):
    return path.lower().endswith(IMAGE_SUFFIXES)


class Predictor:
    """Programs for photos from the inference server, connected on the first photo."""

    def __init__(self, args):
        self.args = args
        self.connection = self.started = None

    def program(self, path):
        if self.connection is None:
            self.connection, self.started = client.connect(self.args.server, self.args.token_file,
                                                           python=self.args.python)
        params = {"image": os.path.abspath(path), "name": path, "category": self.args.category, "formats": [],
                  "fit": self.args.fit, "keep": 1}  # only the best candidate is used: build only that one
        if self.args.known_dimension:
            params["known_dimension"] = self.args.known_dimension
        reply = self.connection.call("predict", params, progress=_print_server_progress)
        return program.from_dict(reply["candidates"][0]["program"])

    def close(self):
        if self.connection is None:
            return
        if self.started is not None:
            try:
                self.connection.call("shutdown", timeout=10)
                self.started.wait(timeout=30)
            except (client.ConnectionFailed, client.ServerError, OSError):
                self.started.kill()
        self.connection.close()


def convert_one(path, out, staging, claimed, predictor=None, resume=False):
    """Build one program (or the program predicted for a photo) and write its FCStd and STEP
    (and the predicted program); returns its result record."""
    stem = program.stem(path)
    if stem in claimed:
        return failure(path, "same output name %r as %s; rename one of them" % (stem, claimed[stem]))
    claimed[stem] = path
    fcstd, step = [os.path.join(out, stem + ext) for ext in (".FCStd", ".step")]
    if resume and os.path.exists(fcstd) and os.path.exists(step):
        return {"program": path, "ok": True, "skipped": True, "fcstd": fcstd, "step": step, "seconds": 0.0}
    started = time.monotonic()
    doc = None
    saved = None
    try:
        prog = predictor.program(path) if is_image(path) else program.load(path)
        doc = FreeCAD.newDocument(stem, stem)
        model = commands.build_program(doc, prog, progress=_print_progress)
        summary = summarize(doc, model)
        write_outputs(doc, model, staging, fcstd, step)
        if is_image(path):
            saved = os.path.join(out, stem + program.SUFFIX)
            program.save(prog, saved)
    except commands.USER_ERRORS + (client.ServerError,) as e:
        return failure(path, e)
    except Exception as e:  # a builder bug: report it for this program, keep going
        traceback.print_exc()
        return failure(path, "internal error: %s: %s" % (type(e).__name__, e))
    finally:
        if doc is not None:
            FreeCAD.closeDocument(doc.Name)
    record = dict({"program": path, "ok": True, "fcstd": fcstd, "step": step,
                   "seconds": round(time.monotonic() - started, 3)}, **summary)
    if saved:
        record["program_file"] = saved
    return record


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


def _print_server_progress(params):
    if "step" in params:
        return  # the sampling steps, one notification each: the stage's summary line follows
    print("server: %s %3.0f%% %s" % (params.get("stage", ""), 100 * params.get("fraction", 0.0),
                                     params.get("message", "")), flush=True)


class Report:
    """One JSON line per program, flushed at once so a crash keeps the lines written so far;
    with `csv_path`, also a CSV table written (atomically) at the end."""

    def __init__(self, path, csv_path=None):
        self.stream = open(path, "a", encoding="utf-8") if path else sys.stderr
        self.csv_path = csv_path
        self.rows = []
        self.failures = 0

    def add(self, record):
        self.failures += not record["ok"]
        self.stream.write(json.dumps(record) + "\n")
        self.stream.flush()
        status = "failed" if not record["ok"] else "skipped (done earlier)" if record.get("skipped") else "ok"
        self.rows.append({"input": record["program"], "status": status, "seconds": record.get("seconds", ""),
                          "bodies": record.get("bodies", ""), "fcstd": record.get("fcstd", ""),
                          "step": record.get("step", ""), "program_file": record.get("program_file", ""),
                          "error": record.get("error", "")})

    def close(self):
        if self.stream is not sys.stderr:
            self.stream.close()
        if self.csv_path:
            text = io.StringIO()
            writer = csv.DictWriter(text, fieldnames=CSV_COLUMNS, lineterminator="\n")
            writer.writeheader()
            writer.writerows(self.rows)
            files.write_text(self.csv_path, text.getvalue())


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
