"""The venv side of a prediction: connect to a running server (or start one with this
interpreter), ask for one photo, and write its best candidate as <stem>.img2cad.json plus
the requested <stem>.stl, <stem>.step and <stem>.overlay.png (photo beside the model drawn
over it), all or none."""

import base64
import json
import os
import shutil
import sys
import tempfile

from freecad_img2cad import client, files, program

from ..clitools import wait_child

OUTPUTS = (("json", program.SUFFIX), ("stl", ".stl"), ("step", ".step"), ("overlay", ".overlay.png"))


def open_server(address=None, token_file=None, options=()):
    """(Client, process this call started or None); raises client.ConnectionFailed."""
    return client.connect(address, token_file, python=sys.executable, options=options)


def stop_started(connection, process):
    """Stop a server `open_server` started (a server that was already running keeps going)."""
    if process is None:
        connection.close()
        return
    try:
        connection.call("shutdown", timeout=10)
    except (client.ConnectionFailed, client.ServerError):
        process.kill()
    connection.close()
    try:
        wait_child(process, 20)
    except Exception:
        process.kill()
        process.wait()


def predict_to_files(connection, image, options, out, formats=("stl", "step"), progress=None):
    """Predict `image` and write its best candidate's program and `formats` (stl, step,
    overlay) into `out`; returns (reply, {kind: path}). Only the best candidate is built."""
    params = dict(options, image=os.path.abspath(image), name=image, formats=list(formats), keep=1)
    reply = connection.call("predict", params, progress=progress)
    best = reply["candidates"][0]
    contents = {"json": program.dumps(program.from_dict(best["program"])).encode("utf-8")}
    if "stl" in formats:
        contents["stl"] = base64.b64decode(best["stl"])
    if "step" in formats:
        contents["step"] = best["step"].encode("utf-8")
    if "overlay" in formats:
        contents["overlay"] = base64.b64decode(best["overlay"])
    return reply, write_all(out, program.stem(image), contents)


def write_all(out, stem, contents):
    """Write every file of `contents` ({kind: bytes}) as OUT/<stem><suffix>: staged in OUT,
    then renamed; if any rename fails the ones already moved are removed."""
    staging = tempfile.mkdtemp(prefix=".img2cad-predict-", dir=out)
    moved = []
    try:
        for kind, suffix in OUTPUTS:
            if kind in contents:
                with open(os.path.join(staging, stem + suffix), "wb") as f:
                    f.write(contents[kind])
        for kind, suffix in OUTPUTS:
            if kind in contents:
                target = os.path.join(out, stem + suffix)
                os.replace(os.path.join(staging, stem + suffix), target)
                moved.append(target)
    except BaseException:
        for path in moved:
            os.unlink(path)
        raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return dict(zip([k for k, _ in OUTPUTS if k in contents], moved))


def summary_record(image, reply=None, files=None, error=None, seconds=None):
    record = {"image": image, "ok": error is None, "seconds": seconds}
    if error is not None:
        record["error"] = error
    if reply is not None:
        best = reply["candidates"][0]
        record.update(files=files, category=best["program"]["category"], parts=best["parts"],
                      solids=best["solids"], volume=best["volume"], score=best["score"], source=best.get("source"),
                      fit=best.get("fit"),
                      candidates=len(reply["candidates"]), rejected=len(reply["rejected"]),
                      stages=reply["seconds"])
    return record


def write_summary(path, records):
    files.write_text(path, json.dumps(records, indent=1) + "\n")
