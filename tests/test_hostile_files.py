"""Hostile files and interruptions (issue 19) and the FreeCADCmd batch (issue 18, defect 9).

A FIFO, a device, a folder, a NUL byte or a huge file is refused without being read: by the
server with one message for all, by the local commands with the reason. A thin strip of a photo
costs no memory. A stopped command leaves no child process and no staging folder. The batch
tells a photo and a program beside it apart, takes folders, keeps stdout for its own lines and
checks --csv before any work; --resume and convert redo an output that is not what it claims.
"""

import base64
import csv
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import tracemalloc

import numpy as np
import pytest
from PIL import Image

from conftest import EXAMPLES, REPO
from freecad_img2cad import client, files, program
from img2cad import freecad_runner
from img2cad.server import images, pipeline, preprocess, protocol, service

from cli_runner import run_cli

CHAIR = os.path.join(EXAMPLES, "chair" + program.SUFFIX)
TABLE = os.path.join(EXAMPLES, "pedestal_table" + program.SUFFIX)
PHOTOS = os.path.join(EXAMPLES, "images")
FREECADCMD = shutil.which("freecadcmd")
needs_freecad = pytest.mark.skipif(FREECADCMD is None, reason="FreeCAD (freecadcmd) is not installed")
TOKEN = "token-for-hostile-tests"


def img2cad(*argv, timeout=60):
    """`img2cad ARGV…` in a child process: a command that hangs fails the test instead of hanging it."""
    return subprocess.run([sys.executable, "-m", "img2cad.cli", *argv], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture
def hostile(tmp_path):
    """Paths no reader may open or read whole: {kind: path}."""
    fifo = tmp_path / "pipe.img2cad.json"
    os.mkfifo(fifo)
    folder = tmp_path / "folder.img2cad.json"
    folder.mkdir()
    huge = tmp_path / "huge.png"
    with open(huge, "wb") as f:
        f.truncate(images.MAX_FILE_BYTES + 1)  # sparse: nothing is written
    return {"fifo": str(fifo), "device": "/dev/zero", "folder": str(folder), "missing": str(tmp_path / "gone.png"),
            "huge": str(huge)}


# ----------------------------------------------------------------------------- the server


@pytest.fixture
def image_server():
    """A server with the real predict method and no models: every request here fails at reading."""
    server = service.Server(TOKEN, pipeline.Pipeline(pipeline.Models(), None).methods(), time_limit=30)
    address = server.listen_tcp()
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield address
    server.shutdown()


def test_the_server_refuses_fifos_devices_folders_nul_bytes_and_huge_files_alike(image_server, hostile):
    paths = dict(hostile, nul="%s\0.png" % hostile["missing"])
    messages = {}
    with client.Client(image_server, TOKEN, timeout=20) as c:
        for kind, path in paths.items():
            started = time.monotonic()
            with pytest.raises(client.ServerError) as e:
                c.call("predict", {"image": path, "name": "photo.jpg"}, timeout=20)
            assert e.value.code == protocol.BAD_INPUT, (kind, e.value.message)
            assert time.monotonic() - started < 5, kind  # refused, not read
            messages[kind] = e.value.message
        assert c.call("health")["status"] == "ok"  # the only worker is free for the next client
    assert len(set(messages.values())) == 1, messages  # nothing tells what the path is, or whether it exists
    assert messages["fifo"].startswith("photo.jpg: cannot read: the server reads only regular files")


# ----------------------------------------------------------------------------- the local commands


def test_validate_names_each_unreadable_program_and_why(hostile):
    done = img2cad("validate", hostile["fifo"], hostile["device"], hostile["folder"], hostile["missing"], CHAIR)
    assert done.returncode == 1
    assert done.stdout.startswith(CHAIR + ": ok")
    assert done.stderr.splitlines() == [
        "error: %s: is a named pipe (FIFO), not a regular file" % hostile["fifo"],
        "error: /dev/zero: is a device, not a regular file",
        "error: %s: is a folder, not a file" % hostile["folder"],
        "error: %s: cannot read (No such file or directory)" % hostile["missing"]]


def test_build_refuses_a_fifo_without_waiting_on_it(tmp_path, hostile):
    out = tmp_path / "out"
    done = img2cad("build", hostile["fifo"], "--out", str(out))
    assert done.returncode == 1
    assert done.stderr == "error: %s: is a named pipe (FIFO), not a regular file\n" % hostile["fifo"]
    assert os.listdir(out) == []


@needs_freecad
def test_fcstd_refuses_a_fifo_without_waiting_on_it(tmp_path, hostile):
    done = img2cad("fcstd", hostile["fifo"], "--out", str(tmp_path / "out"))
    assert done.returncode == 1
    assert done.stderr == "error: %s: is a named pipe (FIFO), not a regular file\n" % hostile["fifo"]


def test_predict_names_the_reason_locally_before_asking_the_server(tmp_path, hostile):
    done = img2cad("predict", hostile["fifo"], hostile["huge"], "--out", str(tmp_path / "out"),
                   "--server", "127.0.0.1:9", "--token-file", str(tmp_path / "none"))
    assert done.returncode == 1
    assert done.stderr.splitlines() == [
        "error: %s: is a named pipe (FIFO), not a regular file" % hostile["fifo"],
        "error: %s: is %d bytes, the limit is %d" % (hostile["huge"], images.MAX_FILE_BYTES + 1, images.MAX_FILE_BYTES)]


# ----------------------------------------------------------------------------- photos


def png(array):
    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format="PNG")
    return buffer.getvalue()


def test_a_thin_strip_of_a_photo_is_cropped_without_a_huge_buffer():
    strip = png(np.full((16, 16384, 3), 200, np.uint8))
    assert len(strip) < 4096  # a tiny file
    rgb, alpha = images.load(strip, "strip.png")
    preprocess.mask_head()  # loaded before measuring
    tracemalloc.start()
    try:
        prepared = preprocess.prepare(rgb, alpha)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert prepared.image.shape == (512, 512, 3) and prepared.mask.shape == (512, 512)
    assert peak < 64 * 2 ** 20, "%d MiB for a 2 KB photo" % (peak >> 20)


# ----------------------------------------------------------------------------- stopped commands


def children(pid):
    try:
        with open("/proc/%d/task/%d/children" % (pid, pid)) as f:
            return [int(p) for p in f.read().split()]
    except FileNotFoundError:
        return []


def is_gone(pid):
    """True once `pid` has exited (a zombie waiting for an init that does not reap counts as gone)."""
    try:
        with open("/proc/%d/stat" % pid) as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


def wait_until(condition, seconds=60):
    deadline = time.monotonic() + seconds
    while not condition():
        assert time.monotonic() < deadline, "timed out waiting"
        time.sleep(0.05)


def start_cli(*argv):
    """`img2cad ARGV…` running, with Ctrl-C's default meaning even where the test runs in the
    background (a shell starts background jobs with SIGINT ignored), and its Python stack
    printed on SIGABRT (see stop_cli)."""
    return subprocess.Popen([sys.executable, "-X", "faulthandler", "-m", "img2cad.cli", *argv], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def stop_cli(cli, stop):
    """Send `stop` and return the command's stderr once it has exited; a command that does not
    exit within 30 s fails the test with the stack it hangs in."""
    cli.send_signal(stop)
    try:
        return cli.communicate(timeout=30)[1]
    except subprocess.TimeoutExpired:
        cli.send_signal(signal.SIGABRT)
        pytest.fail("%s did not stop within 30 s; it hung in:\n%s" % (stop.name, cli.communicate(timeout=30)[1]))


def staging_folders(out, prefix):
    return [n for n in os.listdir(out) if n.startswith(prefix)] if os.path.isdir(out) else []


@pytest.mark.parametrize("stop, message", [(signal.SIGTERM, "error: stopped by SIGTERM\n"),
                                           (signal.SIGINT, "error: interrupted\n")])
def test_a_stopped_build_kills_its_sandbox_and_removes_its_staging_folder(tmp_path, stop, message):
    out = str(tmp_path / "out")
    cli = start_cli("build", CHAIR, "--out", out)
    try:
        wait_until(lambda: children(cli.pid) and staging_folders(out, ".img2cad-build-"))
        (sandbox,) = children(cli.pid)
        err = stop_cli(cli, stop)
    finally:
        cli.kill()
    assert cli.returncode == 128 + stop and err == message
    wait_until(lambda: is_gone(sandbox), 10)
    assert os.listdir(out) == []


def fake_freecadcmd(tmp_path, body):
    script = tmp_path / "freecadcmd.sh"
    script.write_text("#!/bin/sh\n%s\n" % body)
    script.chmod(0o755)
    return str(script)


@needs_freecad
@pytest.mark.parametrize("stop", [signal.SIGTERM, signal.SIGINT])
def test_a_stopped_fcstd_run_kills_freecadcmd_and_what_it_started(tmp_path, stop):
    out = str(tmp_path / "out")
    cli = start_cli("fcstd", CHAIR, "--out", out, "--freecadcmd", fake_freecadcmd(tmp_path, "sleep 600"))
    try:
        wait_until(lambda: children(cli.pid) and children(children(cli.pid)[0]))
        (shell,) = children(cli.pid)
        (sleeper,) = children(shell)
        stop_cli(cli, stop)
    finally:
        cli.kill()
    assert cli.returncode == 128 + stop
    wait_until(lambda: is_gone(shell) and is_gone(sleeper), 10)
    assert os.listdir(out) == []


@needs_freecad
def test_a_killed_fcstd_run_takes_freecadcmd_with_it(tmp_path):
    cli = start_cli("fcstd", CHAIR, "--out", str(tmp_path / "out"), "--freecadcmd",
                    fake_freecadcmd(tmp_path, "exec sleep 600"))
    try:
        wait_until(lambda: children(cli.pid))
        (freecadcmd,) = children(cli.pid)
        cli.kill()  # no handler runs: the kernel's death signal must stop the child
        cli.wait()
        wait_until(lambda: is_gone(freecadcmd), 10)
    finally:
        cli.kill()


# ----------------------------------------------------------------------------- the FreeCADCmd batch


@pytest.fixture
def table_server(tmp_path):
    """A server whose predict answers every photo with the pedestal table, so the FreeCADCmd side
    runs without models: (address, token file)."""
    table = program.to_dict(program.load(TABLE))
    overlay = base64.b64encode(png(np.full((32, 32, 3), 128, np.uint8))).decode()

    def predict(params, job):
        return {"image": params.get("name"), "rejected": [], "seconds": {}, "candidates": [
            {"program": table, "parts": 6, "solids": 1, "volume": 1.0, "score": 1.0, "overlay": overlay}]}

    server = service.Server(TOKEN, {"predict": predict})
    address = server.listen_tcp()
    threading.Thread(target=server.serve_forever, daemon=True).start()
    token_file = tmp_path / "token"
    token_file.write_text(TOKEN)
    yield address, str(token_file)
    server.shutdown()


def batch(tmp_path, *argv):
    """The batch as `freecadcmd -c` runs it, arguments in IMG2CAD_ARGS."""
    env = dict(os.environ, IMG2CAD_ARGS=json.dumps(list(argv)), FREECAD_USER_HOME=str(tmp_path / "fchome"))
    code = freecad_runner.BOOTSTRAP % (freecad_runner.PACKAGE_PARENT, freecad_runner.PACKAGE_PARENT)
    return subprocess.run([FREECADCMD, "-c", code], env=env, capture_output=True, text=True, timeout=240)


def results(stderr):
    return [json.loads(line) for line in stderr.splitlines() if line.startswith('{"program"')]


def copy_into(folder, *paths):
    folder.mkdir(exist_ok=True)
    for path in paths:
        shutil.copy(path, folder)
    return str(folder)


@needs_freecad
def test_batch_converts_a_folder_skips_a_fifo_and_keeps_stdout_for_itself(tmp_path, hostile):
    folder = copy_into(tmp_path / "programs", CHAIR, TABLE)
    out = tmp_path / "out"
    run = batch(tmp_path, hostile["fifo"], folder, "--out", str(out))
    assert run.returncode == 1
    fifo, chair, table = results(run.stderr)
    assert fifo["error"] == "%s: is a named pipe (FIFO), not a regular file" % hostile["fifo"]
    assert chair["ok"] and table["ok"]
    assert sorted(os.listdir(out)) == ["chair.FCStd", "chair.step", "pedestal_table.FCStd", "pedestal_table.step"]
    assert run.stdout.splitlines(), run.stderr
    for line in run.stdout.splitlines():  # no recompute bars, no OCCT banners
        assert line.startswith(("[", "progress: ")), line


@needs_freecad
def test_batch_gives_a_photo_beside_its_program_a_name_of_its_own(tmp_path, table_server):
    folder = copy_into(tmp_path / "mixed", CHAIR, os.path.join(PHOTOS, "chair.jpg"))
    out = tmp_path / "out"
    address, token_file = table_server
    run = batch(tmp_path, folder, "--out", str(out), "--server", address, "--token-file", token_file)
    assert run.returncode == 0, run.stderr[-3000:]
    assert sorted(os.listdir(out)) == ["chair.FCStd", "chair.step", "chair_jpg.FCStd", "chair_jpg.img2cad.json",
                                       "chair_jpg.step"]
    assert program.load(str(out / "chair_jpg.img2cad.json")).category == "table"  # the photo's prediction


@needs_freecad
def test_batch_checks_the_csv_folder_before_any_work(tmp_path):
    out = tmp_path / "out"
    report = tmp_path / "missing" / "report.csv"
    run = batch(tmp_path, CHAIR, "--out", str(out), "--csv", str(report))
    assert run.returncode == 2
    assert run.stderr.strip() == "error: --csv %s: the folder %s does not exist" % (report, report.parent)
    assert not out.exists()


def fake_outputs(out, stem):
    """What an interrupted or foreign earlier run leaves: a truncated FCStd beside a STEP."""
    out.mkdir(exist_ok=True)
    (out / (stem + ".FCStd")).write_bytes(b"PK\x03\x04trun")
    (out / (stem + ".step")).write_text("ISO-10303-21;\n")


@needs_freecad
def test_batch_resume_rebuilds_an_fcstd_that_is_not_one(tmp_path):
    out = tmp_path / "out"
    fake_outputs(out, "chair")
    report = tmp_path / "report.csv"
    run = batch(tmp_path, CHAIR, "--out", str(out), "--resume", "--csv", str(report))
    assert run.returncode == 0, run.stderr[-3000:]
    assert files.is_fcstd(str(out / "chair.FCStd"))
    run = batch(tmp_path, CHAIR, "--out", str(out), "--resume", "--csv", str(report))
    assert run.returncode == 0
    with open(report, newline="") as f:
        assert [r["status"] for r in csv.DictReader(f)] == ["skipped (done earlier)"]


@needs_freecad
def test_convert_converts_again_an_image_whose_fcstd_is_broken(tmp_path, capsys, table_server):
    out = tmp_path / "out"
    fake_outputs(out, "table")
    shutil.copy(TABLE, out / "table.img2cad.json")
    address, token_file = table_server
    argv = ["convert", os.path.join(PHOTOS, "table.jpg"), "--out", str(out), "--server", address,
            "--token-file", token_file]
    assert run_cli(argv) == 0, capsys.readouterr().err
    assert files.is_fcstd(str(out / "table.FCStd"))
    assert run_cli(argv) == 0
    assert "already converted, skipped" in capsys.readouterr().err


def test_waiting_for_a_child_times_out_and_then_reports_its_exit_code():
    from img2cad.clitools import child_options, kill_group, wait_child

    sleeper = subprocess.Popen(["sleep", "30"], **child_options())
    try:
        with pytest.raises(subprocess.TimeoutExpired):
            wait_child(sleeper, 0.2)
        assert sleeper.returncode is None
    finally:
        kill_group(sleeper)
    quick = subprocess.Popen(["sh", "-c", "exit 3"], **child_options())
    assert wait_child(quick, 10) == 3 and wait_child(quick, 10) == 3
