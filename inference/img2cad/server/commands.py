"""`img2cad serve`, `img2cad predict` and `img2cad convert` (options: cli_parsers.py).

serve: the server in the foreground; its first stdout line is
  {"address": "127.0.0.1:PORT", "token_file": "PATH"}; logs go to stderr.
predict: photos -> DIR/<stem>.img2cad.json, .stl, .step and DIR/summary.json, through a
  running server (found in the runtime folder) or one started for the run.
convert: photos -> DIR/<stem>.FCStd, .step, .img2cad.json and .overlay.png (the photo beside
  the result) through the server and FreeCADCmd, with DIR/report.csv; images whose FCStd, STEP
  and program are already there, and are what they claim to be, are skipped (resumable).
Each photo is checked here first (a regular file within the server's size limit), so a local
user learns exactly what is wrong with it; the server refuses the same files with one message.
"""

import csv
import functools
import io
import json
import os
import signal
import sys
import time

from freecad_img2cad import client as wire
from freecad_img2cad import files, program

from .. import clitools, freecad_runner
from .. import pipeline as core
from . import auth, client, images, kernel_worker, pipeline, service

REPORT_COLUMNS = ("image", "status", "seconds", "parts", "category", "source", "fit_iou", "fcstd", "step", "program",
                  "error")


# ----------------------------------------------------------------------------- serve


def serve(args):
    try:
        auth.check_bind_host(args.host, args.allow_remote)
    except ValueError as e:
        print("error: %s" % e, file=sys.stderr)
        return 2
    if args.threads < 1:
        print("error: --threads must be at least 1", file=sys.stderr)
        return 2
    warning = auth.remote_warning(args.host) if not args.unix else None
    if warning:
        print(warning, file=sys.stderr, flush=True)
    models = pipeline.Models(pipeline.predictor_loader(args.structure_model),
                             pipeline.assembler_loader(args.assembler_model), core.default_encoder, core.default_library)
    kernel = kernel_worker.KernelWorker()
    work = pipeline.Pipeline(models, kernel)
    token, token_file = auth.create_token_file("server-%d.token" % os.getpid())
    server = service.Server(token, work.methods(), models.describe, queue_size=args.queue,
                            time_limit=args.time_limit, allow_remote=args.allow_remote)
    server_file = None
    try:
        address = server.listen_unix(args.unix) if args.unix else server.listen_tcp(args.host, args.port)
        server_file = auth.write_server_file(address, token_file)  # before the line: whoever reads it can find us
        print(json.dumps({"address": address, "token_file": token_file}), flush=True)
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
            signal.signal(sig, lambda *_: server.shutdown())
        server.run_on_worker(functools.partial(_use_threads, args.threads))  # where the models will run
        if not args.lazy:
            server.run_on_worker(work.warm_up)
        print("img2cad server listening on %s (pid %d)" % (address, os.getpid()), file=sys.stderr, flush=True)
        server.serve_forever()
    except OSError as e:
        print("error: cannot listen on %s: %s" % (args.unix or "%s:%d" % (args.host, args.port), e.strerror or e),
              file=sys.stderr)
        return 1
    finally:
        kernel.stop()
        _remove(token_file)
        if server_file and wire.discovered_server() == (server.address, token_file):
            _remove(server_file)
    # Leave without the interpreter's shutdown: native threads of torch or OCCT that are still
    # alive can abort it ("terminate called without an active exception") after a clean stop.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def _use_threads(count):
    import torch

    torch.set_num_threads(count)


def _remove(path):
    try:
        os.unlink(path)
    except OSError:
        pass


# ----------------------------------------------------------------------------- predict / convert


def _options(args):
    options = {"category": args.category, "candidates": args.candidates, "steps": args.steps, "fit": args.fit,
               "retrieved": args.retrieved,
               "guidance": not args.no_guidance, "seed": args.seed}
    if args.known_dimension:
        options["known_dimension"] = args.known_dimension
    return options


def _progress(image):
    def show(params):
        if "step" in params:
            return  # one line per sampling step is too many for a terminal; the stage's summary follows
        print("  %s: %s %3.0f%% %s" % (image, params.get("stage", ""), 100 * params.get("fraction", 0),
                                         params.get("message", "")), file=sys.stderr, flush=True)
    return show


def _predict_all(args, photos, out, formats=("stl", "step")):
    """Predict every image into `out`; returns the summary records (one per image)."""
    try:
        connection, started = client.open_server(args.server, args.token_file)
    except (wire.ConnectionFailed, ValueError) as e:
        print("error: %s" % e, file=sys.stderr)
        return None
    records = []
    try:
        for number, image in enumerate(photos, 1):
            mark = time.monotonic()
            print("[%d/%d] %s" % (number, len(photos), image), file=sys.stderr, flush=True)
            try:
                reply, written = client.predict_to_files(connection, image, _options(args), out, formats,
                                                           _progress(image))
            except wire.ServerError as e:
                records.append(client.summary_record(image, error=e.message, seconds=_since(mark)))
            except OSError as e:  # the connection broke or a file could not be written
                records.append(client.summary_record(image, error=str(e), seconds=_since(mark)))
                if isinstance(e, wire.ConnectionFailed):
                    connection, started = _reopen(args, connection, started)
            else:
                records.append(client.summary_record(image, reply, written, seconds=_since(mark)))
    finally:
        if connection is not None:
            client.stop_started(connection, started)
    return records


def _reopen(args, connection, started):
    """After a broken connection, connect again (the server may still be up)."""
    connection.close()
    try:
        return client.open_server(args.server, args.token_file)
    except (wire.ConnectionFailed, ValueError):
        return None, None


def _since(mark):
    return round(time.monotonic() - mark, 3)


def _checked_inputs(args):
    """The images that can be sent: readable regular files with output names of their own."""
    stems, accepted = {}, []
    for image in args.images:
        stem = program.stem(image)
        try:
            files.check_user_file(image, images.MAX_FILE_BYTES)
        except files.UnreadableFile as e:
            print("error: %s" % e, file=sys.stderr)
            continue
        if stem in stems:
            print("error: %s: same output name %r as %s; rename one of them" % (image, stem, stems[stem]), file=sys.stderr)
            continue
        stems[stem] = image
        accepted.append(image)
    return accepted


def predict(args):
    if not clitools.make_output_dir(args.out):
        return 1
    photos = _checked_inputs(args)
    records = _predict_all(args, photos, args.out) if photos else []
    if records is None:
        return 1
    for record in records:
        if record["ok"]:
            print("%s -> %s (%s, %d parts, %.2f s)" % (record["image"], ", ".join(record["files"].values()),
                                                      record["category"], record["parts"], record["seconds"]))
        else:
            print("error: %s" % _with_name(record["image"], record["error"]), file=sys.stderr)
    client.write_summary(os.path.join(args.out, "summary.json"), records)
    return 0 if len(records) == len(args.images) and all(r["ok"] for r in records) else 1


def _with_name(image, error):
    return error if error.startswith(image) else "%s: %s" % (image, error)


def convert(args):
    exe = freecad_runner.find_freecadcmd(args.freecadcmd)
    if exe is None:
        print("error: FreeCADCmd not found; install FreeCAD or pass --freecadcmd EXE", file=sys.stderr)
        return 2
    if not clitools.make_output_dir(args.out):
        return 1
    photos = _checked_inputs(args)
    done = [i for i in photos if _converted(args.out, i)]
    todo = [i for i in photos if i not in done]
    for image in done:
        print("%s: already converted, skipped" % image, file=sys.stderr)
    # FreeCAD writes the STEP; the picture of the photo beside the result is for the user
    records = _predict_all(args, todo, args.out, formats=("overlay",)) if todo else []
    if records is None:
        return 1
    rows = [_row(image, "skipped (done earlier)", args.out) for image in done]
    built = [r for r in records if r["ok"]]
    results, problem = ({}, None)
    if built:
        started = time.monotonic()
        results, problem = freecad_runner.run_batch(exe, [r["files"]["json"] for r in built], args.out, args.timeout)
        per_image = (time.monotonic() - started) / len(built)
    for record in records:
        if not record["ok"]:
            rows.append(_row(record["image"], "failed", args.out, record["seconds"], error=record["error"]))
            continue
        json_path = record["files"]["json"]
        error = freecad_runner.check_result(json_path, results.get(os.path.abspath(json_path)), problem)
        if error:
            for path in record["files"].values():  # nothing partial: the image counts as not converted
                _remove(path)
            rows.append(_row(record["image"], "failed", args.out, record["seconds"], error=error))
        else:
            rows.append(_row(record["image"], "ok", args.out, round(record["seconds"] + per_image, 3), record))
    failed = [r for r in rows if r["status"] == "failed"]
    for row in rows:
        if row["status"] == "failed":
            print("error: %s" % _with_name(row["image"], row["error"]), file=sys.stderr)
        else:
            print("%s: %s -> %s" % (row["image"], row["status"], row["fcstd"]))
    _write_report(os.path.join(args.out, "report.csv"), rows)
    return 0 if not failed and len(rows) == len(args.images) else 1


def _converted(out, image):
    """True if OUT holds this image's FCStd, STEP and program, each what it claims to be (an
    earlier run's damaged or foreign file is converted again)."""
    stem = os.path.join(out, program.stem(image))
    try:
        program.load(stem + program.SUFFIX)
    except program.ProgramError:
        return False
    return files.is_fcstd(stem + ".FCStd") and files.is_step(stem + ".step")


def _row(image, status, out, seconds="", record=None, error=""):
    stem = program.stem(image)
    ok = status != "failed"
    return {"image": image, "status": status, "seconds": seconds,
            "parts": record["parts"] if record else "", "category": record["category"] if record else "",
            "source": (record or {}).get("source") or "", "fit_iou": ((record or {}).get("fit") or {}).get("iou", ""),
            "fcstd": os.path.join(out, stem + ".FCStd") if ok else "",
            "step": os.path.join(out, stem + ".step") if ok else "",
            "program": os.path.join(out, stem + program.SUFFIX) if ok else "", "error": error}


def _write_report(path, rows):
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=REPORT_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    files.write_text(path, text.getvalue())
