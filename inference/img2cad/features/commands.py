"""`img2cad data features --data DIR`: the frozen encoder's features of every view of a
generated dataset, cached beside the images. Resumable: views whose cache was made by the
same weights are kept, the rest computed; a progress line on stderr; one line per failed
view and a non-zero exit when any failed. With --ray ADDRESS the encoder runs as tasks on a
Ray cluster; the images are still read and the caches written by this process.
"""

import os
import sys

from .. import clitools
from ..data import dataset
from ..weightfiles import WeightsError
from . import cache
from .efficientnet import Encoder


def main(args):
    if args.workers < 1:
        print("error: --workers must be at least 1, got %d" % args.workers, file=sys.stderr)
        return 2
    if getattr(args, "ray", None) is not None and not args.ray.strip():
        print("error: --ray needs the address of a Ray cluster (HOST:PORT, or auto)", file=sys.stderr)
        return 2
    try:
        records = dataset.records(args.data)
        encoder = Encoder(threads=args.workers)
    except (dataset.DatasetError, WeightsError) as e:
        print("error: %s" % e, file=sys.stderr)
        return 1
    work = cache.pending(records, encoder.id)
    progress = clitools.Progress(len(records), len(records) - len(work))
    try:
        failures = cache.compute(work, encoder, on_sample=progress.step, ray_address=getattr(args, "ray", None))
    except clitools.ClusterError as e:
        progress.finish()
        print("error: %s" % e, file=sys.stderr)
        return 1
    progress.finish()
    for path, reason in failures:
        print("error: %s: %s" % (path, reason), file=sys.stderr)
    views = sum(len(r.images) for r in records)
    made = sum(len(v) for _, v in work) - len(failures)
    if failures:
        print("error: %d of %d views failed (run again to retry them)" % (len(failures), views), file=sys.stderr)
        return 1
    print("%s: features of %d views by %s (%d made now)" % (os.path.normpath(args.data), views, encoder.id, made))
    return 0
