"""`img2cad data generate`: N objects of a category into DIR, deterministic for --seed,
resumable (complete samples are kept, the rest made), parallel over --workers processes or
over a Ray cluster (--ray ADDRESS), with a progress line on stderr. The manifest, statistics
and contact sheet are written only once every sample exists.

--shard I/N makes only the samples whose index % N == I - 1: the N shard runs together make
exactly the samples of one run without --shard (same ids, same files). Shards may run at
the same time into one folder (each holds a lock of its own); the run that finds all N
samples there writes the manifest. Shards made in separate folders are merged by copying
their sample folders into one and running the command without --shard there (it makes
nothing, and writes the manifest).
"""

import math
import multiprocessing
import os
import re
import shutil
import socket
import sys

from .. import clitools
from . import dataset, sample

LOCK_FILE = ".generate.lock"  # a run of the whole folder; a shard's is .generate-IofN.lock
_SHARD_LOCK = re.compile(r"^\.generate-(\d+)of(\d+)\.lock$")


def main(args):
    problem, shard = _check_args(args)
    if problem:
        print("error: %s" % problem, file=sys.stderr)
        return 2
    root = args.out
    settings = {"category": args.category, "seed": args.seed, "views": args.views, "size": args.size,
                "points": sample.POINTS, "generator": sample.GENERATOR_VERSION,
                "mix": args.mix, "styles": args.styles, "cluttered": args.cluttered}
    if not clitools.make_output_dir(root):
        return 1
    try:
        with _Lock(root, shard):
            return _generate(root, settings, args.n, args.workers, shard, args.ray)
    except (dataset.DatasetError, clitools.ClusterError, OSError) as e:
        print("error: %s" % e, file=sys.stderr)
        return 1


def parse_shard(text):
    """(i, n) of "I/N" with 1 <= I <= N; ValueError naming --shard otherwise."""
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text or "")
    if not m or not 1 <= int(m.group(1)) <= int(m.group(2)):
        raise ValueError("--shard must be I/N with 1 <= I <= N (e.g. 2/5), got %r" % text)
    return int(m.group(1)), int(m.group(2))


def _check_args(args):
    """(problem or None, (i, n) shard)."""
    if args.n < 1:
        return "-n must be at least 1, got %d" % args.n, None
    if args.workers < 1:
        return "--workers must be at least 1, got %d" % args.workers, None
    if args.views < 0:
        return "--views must be 0 or more, got %d" % args.views, None
    if not 64 <= args.size <= 2048:
        return "--size must be from 64 to 2048 pixels, got %d" % args.size, None
    if not 0 <= args.cluttered <= args.views:
        return "--cluttered must be from 0 to --views (%d), got %d" % (args.views, args.cluttered), None
    if args.ray is not None and not args.ray.strip():
        return "--ray needs the address of a Ray cluster (HOST:PORT, or auto)", None
    try:
        shard = parse_shard(args.shard) if args.shard is not None else (1, 1)
    except ValueError as e:
        return str(e), None
    return None, shard


def _in_shard(index, shard):
    return index % shard[1] == shard[0] - 1


def _generate(root, settings, n, workers, shard, ray_address=None):
    dataset.check_settings(root, settings)
    category, seed = settings["category"], settings["seed"]
    _remove_stale_temps(root, category, seed, shard)
    mine = [index for index in range(n) if _in_shard(index, shard)]
    summaries, todo = {}, []
    for index in mine:
        identifier = dataset.sample_id(category, seed, index)
        done = dataset.finished_sample(root, identifier)
        if done is not None:
            summaries[index] = done
        else:
            todo.append((index, identifier, sample.object_seed(category, seed, index), os.path.join(root, identifier),
                         category, settings["views"], settings["size"], settings["mix"], settings["styles"],
                         settings["cluttered"]))
    progress = clitools.Progress(len(mine), len(summaries))
    failures = []
    try:
        for index, summary, error in _run(todo, workers, ray_address):
            if error:
                failures.append(error)
                print("%serror: %s" % ("\n" if progress.tty else "", error), file=sys.stderr)
            else:
                summaries[index] = summary
            progress.step()
    finally:
        progress.finish()
    whole = "" if shard == (1, 1) else "shard %d/%d: " % shard
    if failures:
        print("error: %s%d of %d samples failed; nothing else written (run again to retry them)"
              % (whole, len(failures), len(mine)), file=sys.stderr)
        return 1
    if shard != (1, 1):
        missing = [i for i in range(n) if not _in_shard(i, shard)
                   and not os.path.exists(os.path.join(root, dataset.sample_id(category, seed, i), sample.SAMPLE_FILE))]
        if missing:
            print("%s: %s%d %s samples (%d made now); %d of %d samples of the dataset are still to be made, so no "
                  "manifest yet (the last shard to finish, or a run without --shard, writes it)"
                  % (root, whole, len(mine), category, len(todo), len(missing), n))
            return 0
        for i in range(n):
            if i not in summaries:
                summaries[i] = dataset.finished_sample(root, dataset.sample_id(category, seed, i))
    ordered = [summaries[i] for i in range(n)]
    data = dataset.manifest(settings, ordered)
    dataset.write_json(os.path.join(root, dataset.STATISTICS_FILE), data["statistics"])
    dataset.contact_sheet(root, data["samples"], os.path.join(root, dataset.CONTACT_SHEET))
    dataset.write_json(os.path.join(root, dataset.MANIFEST_FILE), data)
    st = data["statistics"]
    print("%s: %s%d %s samples (%d made now), %d distinct structures, splits %s"
          % (root, whole + "all " if whole else "", n, category, len(todo), st["distinct_structures"],
             " ".join("%s %d" % kv for kv in st["splits"].items())))
    return 0


def _run(tasks, workers, ray_address=None):
    """Yield (index, summary, error) per task, in completion order."""
    if ray_address:
        # A Ray worker may share no disk with this machine: it sends the sample's files back.
        for task, result, error in clitools.ray_unordered(ray_address, _work_remote, ((t, t) for t in tasks)):
            index, identifier, directory = task[0], task[1], task[3]
            if error is None:
                files, error = result
            if error is None:
                try:
                    yield index, sample.write_files(files, directory), None
                    continue
                except OSError as e:
                    error = "%s: %s" % (identifier, e)
            yield index, None, error if error.startswith(identifier) else "%s: %s" % (identifier, error)
        return
    if workers == 1 or len(tasks) <= 1:
        for task in tasks:
            yield _work(task)
        return
    # spawn: every worker starts clean and opens its own offscreen GL context
    with multiprocessing.get_context("spawn").Pool(min(workers, len(tasks))) as pool:
        yield from pool.imap_unordered(_work, tasks)


def _make(task):
    index, identifier, seed, directory, category, views, size, mix, styles, cluttered = task
    return sample.generate(category, seed, views=views, size=size, sample_id=identifier, mix=mix, styles=styles,
                           cluttered=cluttered)


def _work(task):
    index, identifier, directory = task[0], task[1], task[3]
    try:
        return index, sample.write(_make(task), directory), None
    except (sample.GenerationError, OSError) as e:
        return index, None, "%s: %s" % (identifier, e)


def _work_remote(task):
    """On a Ray worker: (files of the sample, None) or (None, error)."""
    try:
        return sample.files_of(_make(task)), None
    except (sample.GenerationError, OSError) as e:
        return None, "%s: %s" % (task[1], e)


def _remove_stale_temps(root, category, seed, shard):
    """Temp folders left by an interrupted run of this shard (a finished sample is always renamed);
    those of other shards' samples may belong to a live run of that shard and are left to it."""
    prefix = "%s-s%d-" % (category, seed)
    for name in os.listdir(root):
        if not name.startswith(sample.TEMP_PREFIX):
            continue
        owner = sample.temp_owner(name)
        if owner and owner.startswith(prefix) and owner[len(prefix):].isdigit() \
                and not _in_shard(int(owner[len(prefix):]), shard):
            continue
        shutil.rmtree(os.path.join(root, name), ignore_errors=True)


def _overlap(a, b):
    """Whether shards a and b (each (i, n)) share a sample index: i - 1 + k n = j - 1 + l m has a solution."""
    return (a[0] - b[0]) % math.gcd(a[1], b[1]) == 0


class _Lock:
    """One generator per sample: a run holds .generate.lock (the whole folder) or .generate-IofN.lock
    (its shard) and refuses to start while a live run holds a lock whose samples overlap its own
    (shards I/N and J/N never do). It takes its own lock before it looks at the others, so of two
    overlapping runs started together at least one sees the other."""

    def __init__(self, root, shard=(1, 1)):
        self.root, self.shard = root, shard
        self.path = os.path.join(root, LOCK_FILE if shard == (1, 1) else ".generate-%dof%d.lock" % shard)

    def __enter__(self):
        try:
            fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            holder = _holder(self.path)
            if holder:
                raise dataset.DatasetError(self.path, "another generator (%s) is writing this folder" % holder) from None
            os.unlink(self.path)  # left by a run that was killed
            fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        with os.fdopen(fd, "w") as f:
            f.write("%d %s\n" % (os.getpid(), socket.gethostname()))
        for name in sorted(os.listdir(self.root)):
            other = (1, 1) if name == LOCK_FILE else _SHARD_LOCK.match(name)
            if not other or os.path.join(self.root, name) == self.path:
                continue
            theirs = other if other == (1, 1) else (int(other.group(1)), int(other.group(2)))
            holder = _holder(os.path.join(self.root, name)) if _overlap(self.shard, theirs) else None
            if holder:
                self.__exit__()
                what = "the whole folder" if theirs == (1, 1) else "shard %d/%d" % theirs
                raise dataset.DatasetError(os.path.join(self.root, name), "another generator (%s) is writing %s, "
                                           "which overlaps this run's samples" % (holder, what))
        return self

    def __exit__(self, *exc):
        if os.path.exists(self.path):
            os.unlink(self.path)


def _holder(path):
    """'pid P[ on HOST]' of the live run holding a lock file; None when it is gone. A run on
    another host (a shared folder) counts as live: delete its lock file by hand if it is not."""
    try:
        with open(path) as f:
            fields = f.read().split()
        pid = int(fields[0]) if fields else 0
    except (OSError, ValueError):
        return None
    host = fields[1] if len(fields) > 1 else None
    if host and host != socket.gethostname():
        return "pid %d on %s; delete %s if that run is gone" % (pid, host, path)
    return "pid %d" % pid if pid and _alive(pid) else None


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
