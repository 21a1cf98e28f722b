"""The standard-library server client as FreeCAD runs it: addresses, refusing FreeCAD's own
executable as the server's interpreter, and a real server started with the venv's Python
(found through the runtime folder), asked for health and a build, then shut down."""

import csv
import os
import shutil
import socket
import tempfile
import unittest

from freecad_img2cad import batch, client, program

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
VENV_PYTHON = os.path.join(REPO, ".venv", "bin", "python")
CHAIR = os.path.join(REPO, "examples", "chair.img2cad.json")
PHOTOS = os.path.join(REPO, "examples", "images")


class AddressTest(unittest.TestCase):
    def test_addresses(self):
        self.assertEqual(client.parse_address("127.0.0.1:8765"), ("tcp", ("127.0.0.1", 8765)))
        self.assertEqual(client.parse_address("[::1]:9"), ("tcp", ("::1", 9)))
        self.assertEqual(client.parse_address("unix:/tmp/s"), ("unix", "/tmp/s"))
        for bad in ("", "localhost", "127.0.0.1:99999", "unix:"):
            with self.assertRaises(ValueError) as e:
                client.parse_address(bad)
            self.assertIn(repr(bad), str(e.exception))

    def test_nobody_listening_names_the_address(self):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]  # free once closed
        with self.assertRaises(client.ConnectionFailed) as e:
            client.Client("127.0.0.1:%d" % port, "token")
        self.assertIn("127.0.0.1:%d" % port, str(e.exception))

    def test_freecad_itself_is_never_started_as_the_server(self):
        with self.assertRaises(client.ConnectionFailed) as e:
            client.start_server("/usr/bin/FreeCAD")
        self.assertIn("is FreeCAD, not the Python of the Img2CAD venv", str(e.exception))


@unittest.skipUnless(os.path.exists(VENV_PYTHON), "no venv at %s" % VENV_PYTHON)
class RealServerTest(unittest.TestCase):
    def setUp(self):
        self.runtime = tempfile.mkdtemp(prefix="img2cad-run-")
        self.saved = os.environ.get("IMG2CAD_RUNTIME_DIR")
        os.environ["IMG2CAD_RUNTIME_DIR"] = self.runtime

    def tearDown(self):
        if self.saved is None:
            os.environ.pop("IMG2CAD_RUNTIME_DIR")
        else:
            os.environ["IMG2CAD_RUNTIME_DIR"] = self.saved
        shutil.rmtree(self.runtime, ignore_errors=True)

    def test_start_find_build_and_stop(self):
        started, process = None, None
        try:
            started, process = client.connect(python=VENV_PYTHON, options=["--lazy"])
            self.assertIsNotNone(process, "nothing was running, so connect must start a server")
            found, again = client.connect()  # the second finds the first through the runtime folder
            self.assertIsNone(again)
            self.assertEqual(found.address, started.address)
            with found:
                health = found.call("health")
                self.assertEqual(health["status"], "ok")
                self.assertEqual(health["pid"], process.pid)
                stages = []
                built = found.call("build", {"program": program.to_dict(program.load(CHAIR)), "formats": []},
                                   progress=lambda p: stages.append(p["stage"]), timeout=120)
            self.assertEqual(built["solids"], 1)
            self.assertEqual(stages[0], "queued")
            with self.assertRaises(client.ServerError) as e:
                started.call("predict", {"image": os.path.join(self.runtime, "nothing.png")})
            self.assertIn("nothing.png: cannot read", e.exception.message)
            self.assertEqual(started.call("shutdown"), {"stopping": True})
            self.assertEqual(process.wait(timeout=30), 0)
            with open(os.path.join(self.runtime, client.LOG_FILE), encoding="utf-8") as f:
                self.assertIn("listening on %s" % started.address, f.read())
        finally:
            if started is not None:
                started.close()
            if process is not None and process.poll() is None:
                process.kill()
                process.wait()

    def test_batch_of_photos_and_programs_reports_each_and_resumes(self):
        connection, process = client.connect(python=VENV_PYTHON, options=[
            "--lazy", "--structure-model", os.path.join(self.runtime, "absent.safetensors")])
        try:
            out = os.path.join(self.runtime, "out")
            report = os.path.join(self.runtime, "report.csv")
            inputs = [os.path.join(PHOTOS, "broken.jpg"), os.path.join(PHOTOS, "table.jpg"), CHAIR]
            self.assertEqual(batch.run(inputs + ["--out", out, "--csv", report]), 1)
            with open(report, newline="", encoding="utf-8") as f:
                rows = list(csv.DictReader(f))
            self.assertEqual([r["status"] for r in rows], ["failed", "failed", "ok"])
            self.assertIn("broken.jpg: the image data is damaged or truncated", rows[0]["error"])
            self.assertIn("absent.safetensors", rows[1]["error"])
            self.assertEqual(sorted(os.listdir(out)), ["chair.FCStd", "chair.step"])
            self.assertEqual(batch.run([CHAIR, "--out", out, "--csv", report, "--resume"]), 0)
            with open(report, newline="", encoding="utf-8") as f:
                self.assertEqual([r["status"] for r in csv.DictReader(f)], ["skipped (done earlier)"])
        finally:
            connection.call("shutdown")
            connection.close()
            process.wait(timeout=30)
