"""What hostile peers without the token cost a real `img2cad serve` (issue 19); prints Markdown.

    .venv/bin/python benchmarks/bench_server_hostile.py [--idle 64] [--oversize 4] [--mib 63] [--runs 5]

Starts `img2cad serve --lazy --port 0` in a subprocess, then: opens IDLE connections that send
nothing (reopening each one the server closes), keeps OVERSIZE connections sending one MIB MiB
token-less line of `{},{},…` after the other, and while that goes on, times a real
authenticated client's `health` (connect included) RUNS times. Reports each latency (or the
error the client got) and the server's memory from /proc/PID/status: resident before, during
and after, and the growth of its peak (VmHWM). The target: answers within 2 s, less than
200 MiB of growth.
"""

import argparse
import json
import os
import select
import socket
import subprocess
import sys
import tempfile
import threading
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO not in sys.path:
    sys.path.insert(0, REPO)

from freecad_img2cad import client  # noqa: E402


def start_server(runtime):
    process = subprocess.Popen([sys.executable, "-m", "img2cad.cli", "serve", "--lazy", "--port", "0"],
                               stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                               env=dict(os.environ, IMG2CAD_RUNTIME_DIR=runtime))
    first = json.loads(process.stdout.readline())
    return process, first["address"], client.read_token(first["token_file"])


def memory_mib(pid):
    """{"VmRSS": MiB, "VmHWM": MiB} of process `pid` (resident now, and its peak so far)."""
    values = {}
    with open("/proc/%d/status" % pid) as f:
        for line in f:
            key, _, rest = line.partition(":")
            if key in ("VmRSS", "VmHWM"):
                values[key] = int(rest.split()[0]) / 1024
    return values


def timed_health(address, token):
    """(seconds, None) for an answered `health` on a fresh connection, or (seconds, error text)."""
    started = time.monotonic()
    try:
        with client.Client(address, token, timeout=10) as c:
            c.call("health", timeout=10)
        return time.monotonic() - started, None
    except client.ServerError as e:
        return time.monotonic() - started, "%d %s" % (e.code, e.message)
    except client.ConnectionFailed as e:
        return time.monotonic() - started, str(e)


class Flood:
    """Hostile peers without the token, kept up until `stop()`: `idle` connections that send
    nothing (each one the server closes is opened again at once) and `oversize` connections
    that each send `line`, over and over."""

    def __init__(self, address, idle, oversize, line):
        host, port = address.rsplit(":", 1)
        self.where, self.line = (host, int(port)), line
        self.stopping = threading.Event()
        self.reopened, self.cut_off, self.sent_whole = 0, 0, 0
        self.idle = [socket.create_connection(self.where) for _ in range(idle)]
        self.threads = [threading.Thread(target=self._keep_idle)] + [
            threading.Thread(target=self._send_oversize) for _ in range(oversize)]
        for thread in self.threads:
            thread.start()

    def stop(self):
        self.stopping.set()
        for thread in self.threads:
            thread.join()
        for sock in self.idle:
            sock.close()

    def _keep_idle(self):
        while not self.stopping.is_set():
            for sock in select.select(self.idle, [], [], 0.01)[0]:
                sock.close()
                self.idle[self.idle.index(sock)] = socket.create_connection(self.where)
                self.reopened += 1

    def _send_oversize(self):
        while not self.stopping.is_set():
            try:
                with socket.create_connection(self.where, timeout=30) as sock:
                    sock.sendall(self.line)
                self.sent_whole += 1
            except OSError:
                self.cut_off += 1  # the server closed the connection long before the end


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--idle", type=int, default=64, help="connections that send nothing (default 64)")
    p.add_argument("--oversize", type=int, default=4, help="connections sending token-less oversize lines (default 4)")
    p.add_argument("--mib", type=int, default=63, help="size of each oversize line in MiB (default 63)")
    p.add_argument("--runs", type=int, default=5, help="timed health requests during the attack, 0.2 s apart "
                                                        "(default 5)")
    args = p.parse_args()
    line = b"[" + b"{}," * (args.mib * 1024 * 1024 // 3) + b"{}]\n"
    with tempfile.TemporaryDirectory() as runtime:
        process, address, token = start_server(runtime)
        try:
            calm, error = timed_health(address, token)
            time.sleep(0.5)
            before = memory_mib(process.pid)
            flood = Flood(address, args.idle, args.oversize, line)
            time.sleep(0.5)  # the flood is under way
            timings = []
            for _ in range(args.runs):
                timings.append(timed_health(address, token))
                time.sleep(0.2)
            during = memory_mib(process.pid)
            flood.stop()
            time.sleep(0.5)
            after = memory_mib(process.pid)
            health_after = timed_health(address, token)
        finally:
            process.kill()
            process.wait()
    attack = "%d idle + %d × %d MiB token-less lines, sustained" % (args.idle, args.oversize, args.mib)
    print("| what | figure |\n|---|---|")
    print("| `health` on the idle server | %s |" % _answer(calm, error))
    for number, (seconds, problem) in enumerate(timings, 1):
        print("| `health` %d under attack (%s) | %s |" % (number, attack, _answer(seconds, problem)))
    print("| `health` after the attack | %s |" % _answer(*health_after))
    print("| the flood meanwhile | %d idle connections reopened after the server closed them; oversize lines: "
          "%d cut off, %d sent whole |" % (flood.reopened, flood.cut_off, flood.sent_whole))
    print("| server resident memory before → during → after | %.0f → %.0f → %.0f MiB |"
          % (before["VmRSS"], during["VmRSS"], after["VmRSS"]))
    print("| server peak (VmHWM) growth | %+.0f MiB |" % (after["VmHWM"] - before["VmHWM"]))


def _answer(seconds, problem):
    if problem is None:
        return "%.1f ms" % (1000 * seconds)
    return "**refused** after %.1f ms: %s" % (1000 * seconds, problem)

if __name__ == "__main__":
    main()
