"""Headless conversion inside freecadcmd: programs or photos -> DIR/<stem>.FCStd and
DIR/<stem>.step (and, for a photo, the predicted DIR/<stem>.img2cad.json).

Run as ``IMG2CAD_ARGS='["a.img2cad.json", "photo.jpg", "FOLDER", "--out", "DIR", "--csv", "DIR/report.csv"]'
freecadcmd -c "from freecad_img2cad import batch; batch.main()"``. A folder stands for the
photos and programs directly in it. Photos are sent to the inference server (--server, else
the running one, else one started with --python); --resume skips inputs whose FCStd and STEP
(and, for a photo, program) are already in --out and are what they claim to be. Arguments
travel in IMG2CAD_ARGS (a JSON list of strings, or a shell-style string) because freecadcmd
opens file arguments as documents and rejects unknown options.

Output names: DIR/<stem>.FCStd and .step, <stem> the file name without its suffixes; a photo
that shares its stem with another input of the run keeps its suffix in it (chair.jpg beside
chair.img2cad.json gives chair_jpg.FCStd), and two inputs still left with one name are refused.
Program files are read only if they are regular files within program.MAX_FILE_BYTES.

stdout carries only the batch's own progress lines (FreeCAD's recompute bars and OCCT's
banners go to stderr); the machine-readable report is one JSON line per input on stderr or in
--result FILE: ``{"program", "ok", "fcstd", "step", "pads", "pockets", "volume", "seconds"}``
or ``{"program", "ok": false, "error"}``. One failing input does not stop the others; each
output appears complete or not at all. Exit code: 0 all built, 1 any failure, 2 bad arguments
(also a --csv or --result whose folder does not exist, found before any work), 130 stopped by
Ctrl-C or SIGTERM (the staging folder is removed).
"""

import argparse
import collections
import csv
import io
import json
import os
import shlex
import shutil
import signal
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
    p.add_argument("programs", nargs="+", metavar="INPUT", help="programs, photos and folders of them")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
    p.add_argument("--result", metavar="FILE", help="append the JSON result lines here instead of stderr")
    p.add_argument("--staging", metavar="DIR", help="scratch folder on the same file system as --out")
    p.add_argument("--csv", metavar="FILE", help="also write a CSV report (status, time, bodies, error per input)")
    p.add_argument("--resume", action="store_true", help="skip inputs whose outputs are already in --out")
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
    """Convert every input named in `argv`; returns the exit code (never calls exit)."""
    try:
        args = parse_args(argv)
        check_report_paths(args)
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
    inputs = expand_folders(args.programs)
    stems = output_stems([path for path, problem in inputs if not problem])
    report = Report(args.result, args.csv)
    predictor = Predictor(args)
    try:
        claimed = {}
        for number, (path, problem) in enumerate(inputs, 1):
            print("[%d/%d] %s" % (number, len(inputs), path), flush=True)
            report.add(failure(path, problem) if problem else
                       convert_one(path, stems[path], out, staging, claimed, predictor, args.resume))
    finally:
        if not args.staging:
            shutil.rmtree(staging, ignore_errors=True)
        predictor.close()
    try:
        report.close()
    except OSError as e:
        print("error: cannot write the report: %s" % e, file=sys.stderr)
        return 1
    return 1 if report.failures else 0


def check_report_paths(args):
    """UsageError unless --csv and --result name files in existing folders: said before any
    work, not after the models were built."""
    for option, path in (("--csv", args.csv), ("--result", args.result)):
        if not path:
            continue
        folder = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(folder):
            raise UsageError("%s %s: the folder %s does not exist" % (option, path, folder))
        if os.path.isdir(path):
            raise UsageError("%s %s: is a folder, not a file" % (option, path))


def expand_folders(paths):
    """[(input, problem or None)]: each folder replaced by the photos and programs directly in
    it, in name order (a folder with none is an input with a problem)."""
    inputs = []
    for path in paths:
        if not os.path.isdir(path):
            inputs.append((path, None))
            continue
        try:
            names = os.listdir(path)
        except OSError as e:
            inputs.append((path, "cannot read the folder (%s)" % (e.strerror or e)))
            continue
        found = sorted(os.path.join(path, name) for name in names if is_image(name) or is_program(name))
        inputs.extend((found_path, None) for found_path in found)
        if not found:
            inputs.append((path, "a folder with no photos (%s) or programs (%s) in it"
                           % (", ".join(IMAGE_SUFFIXES), program.SUFFIX)))
    return inputs


def output_stems(paths):
    """{input: output stem}: the file name without its suffixes; a photo that shares its stem
    with another input keeps its suffix as well (chair.jpg beside chair.img2cad.json -> chair_jpg),
    so a photo and the program beside it are both converted."""
    count = collections.Counter(program.stem(p) for p in paths)
    return {p: _with_suffix(p) if is_image(p) and count[program.stem(p)] > 1 else program.stem(p) for p in paths}


def _with_suffix(path):
    return "%s_%s" % (program.stem(path), os.path.splitext(path)[1].lstrip(".").lower())


def is_image(path):
    return path.lower().endswith(IMAGE_SUFFIXES)


def is_program(path):
    return path.lower().endswith(program.SUFFIX)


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


def convert_one(path, stem, out, staging, claimed, predictor=None, resume=False):
    """Build one program (or the program predicted for a photo) and write its FCStd and STEP
    as OUT/STEM (and the predicted program); returns its result record."""
    if stem in claimed:
        return failure(path, "same output name %r as %s; rename one of them" % (stem, claimed[stem]))
    claimed[stem] = path
    fcstd, step = [os.path.join(out, stem + ext) for ext in (".FCStd", ".step")]
    saved = os.path.join(out, stem + program.SUFFIX) if is_image(path) else None
    if resume and done_earlier(fcstd, step, saved):
        return {"program": path, "ok": True, "skipped": True, "fcstd": fcstd, "step": step, "seconds": 0.0}
    started = time.monotonic()
    doc = None
    try:
        prog = predictor.program(path) if is_image(path) else program.load(path)
        doc = FreeCAD.newDocument(stem, stem)
        model = commands.build_program(doc, prog, progress=_print_progress)
        summary = summarize(doc, model)
        write_outputs(doc, model, staging, fcstd, step)
        if saved:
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


def done_earlier(fcstd, step, saved_program=None):
    """True if an earlier run left a real FCStd and STEP (and the photo's program) here: a file
    that merely has the name, such as a truncated FCStd, is built again."""
    if not (files.is_fcstd(fcstd) and files.is_step(step)):
        return False
    if saved_program is None:
        return True
    try:
        program.load(saved_program)
    except (program.ProgramError, OSError):
        return False
    return True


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
    signal.signal(signal.SIGTERM, _interrupt)
    _native_output_to_stderr()
    try:
        code = run(args_from_environment())
    except UsageError as e:
        print("error: %s" % e, file=sys.stderr)
        code = 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        code = 130
    except BaseException:
        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _interrupt(signum, frame):
    """SIGTERM as Ctrl-C: the `finally` blocks run and remove the staging folder."""
    raise KeyboardInterrupt()


def _native_output_to_stderr():
    """FreeCAD's recompute bars and OCCT's STEP banners write straight to file descriptor 1:
    point it at stderr, and give Python's stdout a descriptor of its own on the real stdout."""
    sys.stdout.flush()
    own = os.dup(1)
    os.dup2(2, 1)
    sys.stdout = os.fdopen(own, "w", buffering=1, encoding="utf-8")
