"""Encoder features cached beside each view of a dataset, so training reads them instead of
running the frozen encoder on every image of every epoch.

`<sample>/view_KK.jpg` gets `<sample>/view_KK.features.npz`: float16 `s16` (112, 14, 14),
`s32` (320, 7, 7) and `embedding` (1280,), plus the `weights_id` of the encoder that made
them. A file made by other weights counts as stale: it is recomputed, and `load` refuses it.
Files are written whole (temp file + rename), so an interrupted run leaves only good files.
"""

import os
import zipfile

import numpy as np

from freecad_img2cad import files

from ..data.dataset import DatasetError
from .efficientnet import WEIGHTS_ID

SUFFIX = ".features.npz"
ARRAYS = ("s16", "s32", "embedding")
BATCH = 4  # views per forward pass: on CPU the time per image grows beyond 4 (24 ms up to 4, 34 at 16)
UNREADABLE = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile)


class CacheError(DatasetError):
    """A cache file is missing, stale or unreadable: `path` names it, `reason` says why."""


def path_of(record, view):
    """The cache file of a record's view: its image's path with SUFFIX for the image suffix."""
    return os.path.splitext(record.images[view])[0] + SUFFIX


def load(record, view=0, weights_id=WEIGHTS_ID):
    """{"s16", "s32", "embedding"} float16 arrays of one view, as cached by `weights_id`."""
    path = path_of(record, view)
    if not os.path.exists(path):
        raise CacheError(path, "no cached features; run `img2cad data features --data DIR` on its dataset")
    try:
        with np.load(path) as z:
            found, arrays = str(z["weights_id"]), {name: z[name] for name in ARRAYS}
    except UNREADABLE as e:
        raise CacheError(path, "unreadable features file (%s); rerun `img2cad data features`"
                         % (str(e) or type(e).__name__)) from None
    if found != weights_id:
        raise CacheError(path, "stale features made by encoder %s, not %s; rerun `img2cad data features`"
                         % (found, weights_id))
    return arrays


def pending(records, weights_id):
    """[(record, [view, ...])] of the views whose cache is missing, stale or unreadable."""
    out = []
    for record in records:
        views = [k for k in range(len(record.images)) if _weights_id(path_of(record, k)) != weights_id]
        if views:
            out.append((record, views))
    return out


def compute(work, encoder, batch_size=BATCH, on_sample=None, ray_address=None):
    """Encode and write the views of `work` (from `pending`), several samples per forward pass.
    Returns [(path, reason)] of the views that failed; `on_sample()` is called per sample done.
    With `ray_address` the forward passes run as tasks on that Ray cluster (clitools.ray_unordered),
    each worker with an encoder of its own; reading and writing stay here."""
    failures = []

    def batches():  # ((chunk, targets), images), the images read here
        for chunk in _chunks(work, batch_size):
            images, targets = [], []
            for record, views in chunk:
                for k in views:
                    try:
                        images.append(record.image(k))
                        targets.append((record, k))
                    except (OSError, ValueError) as e:
                        failures.append((record.images[k], "cannot read the image (%s)" % e))
            yield (chunk, targets), images

    if ray_address:
        from .. import clitools

        results = clitools.ray_unordered(ray_address, _encode_remote, batches())
    else:
        results = ((key, encoder.encode(images) if images else {}, None) for key, images in batches())
    for (chunk, targets), features, error in results:
        for i, (record, k) in enumerate(targets):
            if error:
                failures.append((record.images[k], error))
                continue
            try:
                _write(path_of(record, k), {name: features[name][i] for name in ARRAYS}, encoder.id)
            except OSError as e:
                failures.append((path_of(record, k), "cannot write (%s)" % (e.strerror or e)))
        if on_sample:
            for _ in chunk:
                on_sample()
    return failures


_REMOTE = {}


def _encode_remote(images):
    """On a Ray worker: the features of `images` (float16, as cached) by this process's encoder."""
    if not images:
        return {}
    if "encoder" not in _REMOTE:
        from .efficientnet import Encoder

        _REMOTE["encoder"] = Encoder(threads=1)
    features = _REMOTE["encoder"].encode(images)
    return {name: np.asarray(features[name], np.float16) for name in ARRAYS}


def ensure(records, encoder, batch_size=BATCH):
    """Bring the cache of `records` up to date for `encoder`; CacheError naming the first view
    that failed, if any did."""
    failures = compute(pending(records, encoder.id), encoder, batch_size)
    if failures:
        path, reason = failures[0]
        more = " (and %d more views failed)" % (len(failures) - 1) if len(failures) > 1 else ""
        raise CacheError(path, reason + more)


def _chunks(work, batch_size):
    """Consecutive groups of (record, views) with at most batch_size views (at least one sample)."""
    chunk, size = [], 0
    for record, views in work:
        if chunk and size + len(views) > batch_size:
            yield chunk
            chunk, size = [], 0
        chunk.append((record, views))
        size += len(views)
    if chunk:
        yield chunk


def _weights_id(path):
    """The weights id inside a cache file (only that member is read); None if absent or unreadable."""
    try:
        with np.load(path) as z:
            return str(z["weights_id"])
    except UNREADABLE:
        return None


def _write(path, arrays, weights_id):
    with files.atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, weights_id=np.array(weights_id), **{k: np.asarray(v, np.float16) for k, v in arrays.items()})
