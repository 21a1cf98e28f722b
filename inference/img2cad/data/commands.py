"""`img2cad data generate`: N objects of a category into DIR, deterministic for --seed,
resumable (complete samples are kept, the rest made), parallel over --workers processes,
with a progress line on stderr. The manifest, statistics and contact sheet are written
only once every sample exists.
"""

import multiprocessing
import os
import shutil
import sys
import time

from .. import clitools
from . import dataset, sample

LOCK_FILE = ".generate.lock"


def main(args):
    problem = _check_args(args)
    if problem:
        print("error: %s" % problem, file=sys.stderr)
        return 2
    root = args.out
    settings = {"category": args.category, "seed": args.seed, "views": args.views, "size": args.size,
                "points": sample.POINTS, "generator": sample.GENERATOR_VERSION}
    if not clitools.make_output_dir(root):
        return 1
    try:
        with _Lock(root):
            return _generate(root, settings, args.n, args.workers)
    except (dataset.DatasetError, OSError) as e:
        print("error: %s" % e, file=sys.stderr)
        return 1


def _check_args(args):
    if args.n < 1:
        return "-n must be at least 1, got %d" % args.n
    if args.workers < 1:
        return "--workers must be at least 1, got %d" % args.workers
    if args.views < 0:
        return "--views must be 0 or more, got %d" % args.views
    if not 64 <= args.size <= 2048:
        return "--size must be from 64 to 2048 pixels, got %d" % args.size
    return None


def _generate(root, settings, n, workers):
    dataset.check_settings(root, settings)
    _remove_stale_temps(root)
    category, seed = settings["category"], settings["seed"]
    summaries, todo = {}, []
    for index in range(n):
        identifier = dataset.sample_id(category, seed, index)
        done = dataset.finished_sample(root, identifier)
        if done is not None:
            summaries[index] = done
        else:
            todo.append((index, identifier, sample.object_seed(category, seed, index), os.path.join(root, identifier),
                         category, settings["views"], settings["size"]))
    progress = _Progress(n, len(summaries))
    failures = []
    for index, summary, error in _run(todo, workers):
        if error:
            failures.append(error)
            print("%serror: %s" % ("\n" if progress.tty else "", error), file=sys.stderr)
        else:
            summaries[index] = summary
        progress.step()
    progress.finish()
    if failures:
        print("error: %d of %d samples failed; nothing else written (run again to retry them)" % (len(failures), n),
              file=sys.stderr)
        return 1
    ordered = [summaries[i] for i in range(n)]
    data = dataset.manifest(settings, ordered)
    dataset.write_json(os.path.join(root, dataset.STATISTICS_FILE), data["statistics"])
    dataset.contact_sheet(root, data["samples"], os.path.join(root, dataset.CONTACT_SHEET))
    dataset.write_json(os.path.join(root, dataset.MANIFEST_FILE), data)
    st = data["statistics"]
    print("%s: %d %s samples (%d made now), %d distinct structures, splits %s"
          % (root, n, category, len(todo), st["distinct_structures"],
             " ".join("%s %d" % kv for kv in st["splits"].items())))
    return 0


def _run(tasks, workers):
    """Yield (index, summary, error) per task, in completion order."""
    if workers == 1 or len(tasks) <= 1:
        for task in tasks:
            yield _work(task)
        return
    # spawn: every worker starts clean and opens its own offscreen GL context
    with multiprocessing.get_context("spawn").Pool(min(workers, len(tasks))) as pool:
        yield from pool.imap_unordered(_work, tasks)


def _work(task):
    index, identifier, seed, directory, category, views, size = task
    try:
        made = sample.generate(category, seed, views=views, size=size, sample_id=identifier)
        return index, sample.write(made, directory), None
    except (sample.GenerationError, OSError) as e:
        return index, None, "%s: %s" % (identifier, e)


def _remove_stale_temps(root):
    """Temp folders left by an interrupted run (a finished sample is always renamed)."""
    for name in os.listdir(root):
        if name.startswith(sample.TEMP_PREFIX):
            shutil.rmtree(os.path.join(root, name), ignore_errors=True)


class _Lock:
    """One generator per folder: a second one would race on the same samples."""

    def __init__(self, root):
        self.path = os.path.join(root, LOCK_FILE)

    def __enter__(self):
        try:
            fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            pid = _read_pid(self.path)
            if pid and _alive(pid):
                raise dataset.DatasetError(self.path, "another generator (pid %d) is writing this folder" % pid) from None
            os.unlink(self.path)  # left by a run that was killed
            fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        with os.fdopen(fd, "w") as f:
            f.write("%d\n" % os.getpid())
        return self

    def __exit__(self, *exc):
        if os.path.exists(self.path):
            os.unlink(self.path)


def _read_pid(path):
    try:
        with open(path) as f:
            return int(f.read().strip() or 0)
    except (OSError, ValueError):
        return 0


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class _Progress:
    """A progress bar on stderr: redrawn in place on a terminal, a line every 10 % otherwise."""

    WIDTH = 30

    def __init__(self, total, done):
        self.total, self.done, self.skipped = total, done, done
        self.start = time.monotonic()
        self.tty = sys.stderr.isatty()
        self.last_decile = -1
        self._draw()

    def step(self):
        self.done += 1
        self._draw()

    def _draw(self):
        made = self.done - self.skipped
        elapsed = time.monotonic() - self.start
        rate = made / elapsed if elapsed > 0 and made else 0.0
        left = (self.total - self.done) / rate if rate else float("nan")
        filled = int(self.WIDTH * self.done / self.total)
        line = "[%s%s] %d/%d  %.2f samples/s  ETA %s%s" % (
            "#" * filled, "." * (self.WIDTH - filled), self.done, self.total, rate,
            "--" if left != left else "%d:%02d" % divmod(int(left), 60),
            "  (%d already there)" % self.skipped if self.skipped else "")
        if self.tty:
            print("\r" + line, end="", file=sys.stderr, flush=True)
        elif self.done * 10 // self.total != self.last_decile or self.done == self.total:
            self.last_decile = self.done * 10 // self.total
            print(line, file=sys.stderr, flush=True)

    def finish(self):
        if self.tty:
            print(file=sys.stderr)
