"""Speed and memory of the server as a user meets them:
``python -m img2cad.server.benchmark IMAGE... [--runs N] [--category CAT]`` prints JSON with
the cold start (process start -> address line -> models loaded -> first answer), the warm
latency per image (median of N predict calls with `img2cad predict`'s defaults: its number of
candidates, the best one built, STL + STEP, CAD build included; a call that ends in an error,
e.g. no buildable candidate, counts and is listed) and the resident memory of the server
process and of its kernel child."""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

from freecad_img2cad import client

from .cli_parsers import DEFAULT_CANDIDATES

READY_LIMIT_S = 600


def memory_mb(pid):
    """Resident and peak resident memory (MB) of the server process alone, of its children
    (the kernel child) and of both together."""
    children = _children(pid)
    figures = {"server_rss": rss_mb([pid]), "server_peak_rss": rss_mb([pid], "VmHWM"),
               "kernel_child_rss": rss_mb(children), "kernel_child_peak_rss": rss_mb(children, "VmHWM")}
    figures["total_rss"] = round(figures["server_rss"] + figures["kernel_child_rss"], 1)
    return figures


def rss_mb(pids, field="VmRSS"):
    """Resident (or, with VmHWM, peak resident) memory of the processes `pids`, in MB."""
    total = 0
    for p in pids:
        try:
            with open("/proc/%d/status" % p) as f:
                total += next(int(line.split()[1]) for line in f if line.startswith(field + ":"))
        except (OSError, StopIteration):
            pass
    return round(total / 1024.0, 1)


def _children(pid):
    found = []
    for task in os.listdir("/proc/%d/task" % pid):
        try:
            with open("/proc/%d/task/%s/children" % (pid, task)) as f:
                found += [int(c) for c in f.read().split()]
        except OSError:
            pass
    return found + [g for c in found for g in _children(c)]


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m img2cad.server.benchmark", description=__doc__.split("\n\n")[0])
    p.add_argument("images", nargs="+")
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--category", default="auto")
    p.add_argument("--candidates", type=int, default=DEFAULT_CANDIDATES)
    p.add_argument("--structure-model", metavar="PATH", help="stage-1 weights for the server (default: shipped)")
    args = p.parse_args(argv)
    os.environ["IMG2CAD_RUNTIME_DIR"] = tempfile.mkdtemp(prefix="img2cad-bench-")
    started = time.monotonic()
    options = ["--structure-model", args.structure_model] if args.structure_model else []
    process, address, token_file = client.start_server(sys.executable, options)
    first_line = time.monotonic() - started
    try:
        with client.Client.from_token_file(address, token_file) as c:
            ready = _wait_for_models(c, args.category)
            loaded = time.monotonic() - started
            params = {"category": args.category, "candidates": args.candidates, "keep": 1, "formats": ["stl", "step"]}
            first_answer, _ = _timed(c, dict(params, image=os.path.abspath(args.images[0])))
            per_image, stages, failures = {}, {}, []
            for image in args.images:
                times = []
                for run in range(args.runs):
                    seconds, reply = _timed(c, dict(params, image=os.path.abspath(image), seed=run))
                    times.append(seconds)
                    if isinstance(reply, client.ServerError):
                        failures.append("%s: %s" % (image, reply.message))
                        continue
                    for stage, spent in reply["seconds"].items():
                        stages.setdefault(stage, []).append(spent)
                per_image[image] = round(statistics.median(times), 3)
            result = {
                "cold_start_s": {"address_line": round(first_line, 3), "models_loaded": round(loaded, 3),
                                 "first_predict": round(first_answer, 3), "models": ready},
                "warm_latency_s": {"median_over_images": round(statistics.median(per_image.values()), 3),
                                   "per_image": per_image, "runs_per_image": args.runs,
                                   "stage_medians": {k: round(statistics.median(v), 4) for k, v in stages.items()},
                                   "failed_runs": failures},
                "memory_mb": memory_mb(process.pid),
                "cpus": os.cpu_count(),
            }
    finally:
        process.terminate()  # the server shuts down cleanly on SIGTERM
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            process.kill()
    print(json.dumps(result, indent=1))
    return 0


def _timed(connection, params):
    """(seconds, reply or the ServerError): an answer that is an error still counts as latency."""
    mark = time.monotonic()
    try:
        reply = connection.call("predict", params, timeout=READY_LIMIT_S)
    except client.ServerError as e:
        reply = e
    return time.monotonic() - mark, reply


def _wait_for_models(connection, category):
    """Poll health until the structure model and the category's assembler are loaded (or failed)."""
    wanted = ["structure"] + (["assembler:%s" % category] if category != "auto" else [])
    deadline = time.monotonic() + READY_LIMIT_S
    while time.monotonic() < deadline:
        models = connection.call("health")["models"]
        if all(models[k]["loaded"] or models[k]["error"] for k in wanted):
            return {k: models[k] for k in wanted}
        time.sleep(0.1)
    raise SystemExit("the models did not load within %d s" % READY_LIMIT_S)


if __name__ == "__main__":
    sys.exit(main())
