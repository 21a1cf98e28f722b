"""The retrieval library: training programs of one category with the frozen image embedding
of their frontal render (and of their other renders, where the data has them) and their
silhouettes, shipped with the models, so a photo's nearest programs are candidates.

One `.npz` per category in weights/: the embeddings of the frontal views framed as
pre-processing frames a photo (float16, L2-normalised, projected onto
the library's first PCA_DIMS principal axes of the frozen encoder's pooled features, the
projection stored with them), optionally the same of every other view with the program each
belongs to (a program is as near as its nearest view: a photo from the side or in a room
looks more like another program's side or room view than like its own frontal render),
each program's silhouette bank (fit.bank: a ring of views,
bit-packed, xz-compressed: a third smaller than the npz's deflate), every program as
zlib-compressed JSON, the object ids and styles, and the encoder's weights id (a library
built with other features is refused).

A photo's neighbours are ranked by the embedding's similarity (cosine, or minus the squared
distance under the metric learned from shapes that the library may carry: library_metric) and,
when the photo's object mask is known, by how well the best view of each silhouette bank matches it: both
standardised over the library and summed with SHAPE_WEIGHT on the silhouette. On the
benchmark the mask alone picked better tables and storage than the embedding, the
embedding better chairs, and the sum better than either (docs/benchmarks.md).
Held-out styles (data.dataset.HELDOUT_STYLES) are never put in, so the benchmark's
held-out split stays unseen. `img2cad library build` makes one from generated datasets.
"""

import json
import lzma
import os
import sys
import zlib
from dataclasses import dataclass

import numpy as np

from freecad_img2cad import program

from .data import dataset
from .fit import bank

FORMAT = "img2cad-library"
VERSION = 2
PCA_DIMS = 256
SHAPE_WEIGHT = 1.0  # the silhouette's standardised score against the embedding's
WEIGHTS_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "weights")
EMBED_BATCH = 32


def framed(record, view=0):
    """A record's view (the frontal one by default) cropped and scaled the way pre-processing
    frames a user's photo (its exact mask gives the crop), so stored and queried embeddings see
    the object alike."""
    from .server import preprocess

    return preprocess.prepare(record.image(view), record.mask(view)).image


class LibraryError(ValueError):
    def __init__(self, path, reason):
        self.path, self.reason = path, reason
        super().__init__("%s: %s" % (path, reason))


def shipped_path(category):
    return os.path.join(WEIGHTS_DIR, "library-%s.npz" % category)


@dataclass
class Neighbour:
    program: object  # metadata.candidate says it came from the library
    id: str
    similarity: float  # the embedding's similarity (see Library.similarity)
    view: object  # the bank's best viewpoint for the mask (fit.viewpoint numbers), None without a mask


class Library:
    def __init__(self, category, mean, axes, embeddings, silhouettes, blobs, ids, styles, encoder_id, meta,
                 metric=None, view_embeddings=None, view_owners=None):
        self.category, self.mean, self.axes = category, mean, axes
        self.embeddings, self.silhouettes, self.blobs = embeddings, silhouettes, blobs
        self.view_embeddings, self.view_owners = view_embeddings, view_owners  # other views, and their programs
        self.ids, self.styles, self.encoder_id, self.meta = ids, styles, encoder_id, meta
        self._silhouette_counts = None
        self.metric = self._mapped = self._mapped_views = None
        if metric is not None:
            self.set_metric(metric)

    def set_metric(self, metric):
        """Rank by minus the squared distance under `metric` (R, D), learned by library_metric."""
        metric = np.asarray(metric, np.float32)
        if metric.ndim != 2 or metric.shape[1] != self.embeddings.shape[1]:
            raise ValueError("a metric of shape %s for embeddings of %d dimensions"
                             % (metric.shape, self.embeddings.shape[1]))
        self.metric = metric
        self._mapped = self.embeddings.astype(np.float32) @ self.metric.T
        if self.view_embeddings is not None:
            self._mapped_views = self.view_embeddings.astype(np.float32) @ self.metric.T

    def __len__(self):
        return len(self.ids)

    def project(self, vectors):
        """Encoder embeddings (N, D) -> unit vectors in the library's space."""
        z = (np.asarray(vectors, np.float32) - self.mean) @ self.axes.T
        return z / np.maximum(np.linalg.norm(z, axis=1, keepdims=True), 1e-12)

    def scores(self, vector, mask=None):
        """Per program: the embedding's similarity (see similarity), and with a mask the silhouette IoU
        at its bank's best view and that view's index (else None, None)."""
        similarity = self.similarity(self.project(vector[None])[0])
        if mask is None or not np.any(mask):
            return similarity, None, None
        if self._silhouette_counts is None:
            self._silhouette_counts = bank.counts(self.silhouettes)
        overlap = bank.ious(self.silhouettes, mask, self._silhouette_counts)
        return similarity, overlap.max(axis=1), overlap.argmax(axis=1)

    def similarity(self, z):
        """Of every program to a query `z` in the library's space: the cosine, or with a learned
        metric minus the squared distance under it; the best over the program's views."""
        out = self._row_similarity(self.embeddings, self._mapped, z)
        if self.view_embeddings is not None:
            np.maximum.at(out, self.view_owners, self._row_similarity(self.view_embeddings, self._mapped_views, z))
        return out

    def _row_similarity(self, rows, mapped, z):
        """Of each embedding row (`mapped`: the rows under the metric) to `z`."""
        if self.metric is None:
            return rows.astype(np.float32) @ z
        return -((mapped - self.metric @ z) ** 2).sum(axis=1)

    def nearest(self, vector, k=1, mask=None):
        """The k nearest Neighbours of an image embedding, nearest first; with the photo's
        object `mask`, its silhouette counts too (see the module's docstring)."""
        similarity, overlap, views = self.scores(vector, mask)
        score = similarity if overlap is None else fused(similarity, overlap)
        order = np.argsort(-score, kind="stable")[:k]
        return [Neighbour(self.program(i), self.ids[i], float(similarity[i]),
                          None if views is None else tuple(float(v) for v in bank.VIEWS[views[i]])) for i in order]

    def program(self, i):
        prog = program.loads(zlib.decompress(self.blobs[i]).decode("utf-8"), "%s[%s]" % (self.category, self.ids[i]))
        return program.Program(prog.category, prog.parts, prog.symmetry,
                               {"candidate": {"source": "library", "id": self.ids[i]}})

    def save(self, path):
        offsets = np.cumsum([0] + [len(b) for b in self.blobs]).astype(np.int64)
        tmp = path + ".tmp.npz"
        extra = {} if self.metric is None else {"metric": self.metric.astype(np.float32)}
        if self.view_embeddings is not None:
            extra.update(view_embeddings=self.view_embeddings.astype(np.float16),
                         view_owners=self.view_owners.astype(np.int32))
        np.savez_compressed(tmp, mean=self.mean.astype(np.float32), axes=self.axes.astype(np.float16),
                            embeddings=self.embeddings.astype(np.float16),
                            silhouettes_xz=np.frombuffer(lzma.compress(self.silhouettes.tobytes()), np.uint8),
                            silhouettes_shape=np.array(self.silhouettes.shape, np.int64),
                            blob=np.frombuffer(b"".join(self.blobs), np.uint8), offsets=offsets,
                            ids=np.array(self.ids), styles=np.array(self.styles),
                            meta=np.array(json.dumps(dict(self.meta, format=FORMAT, version=VERSION,
                                                          category=self.category, encoder=self.encoder_id))),
                            **extra)
        os.replace(tmp, path)


def load(path):
    if not os.path.isfile(path):
        raise LibraryError(path, "no retrieval library here (make one with `img2cad library build`)")
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            if meta.get("format") != FORMAT or meta.get("version") != VERSION:
                raise LibraryError(path, "not an img2cad library of version %d" % VERSION)
            blob, offsets = z["blob"].tobytes(), z["offsets"]
            blobs = [blob[offsets[i]:offsets[i + 1]] for i in range(len(offsets) - 1)]
            shape = tuple(int(v) for v in z["silhouettes_shape"])
            if shape[1:] != (len(bank.VIEWS), bank.BYTES):
                raise LibraryError(path, "silhouettes of another bank (%s); rebuild it with `img2cad library build`"
                                   % (shape[1:],))
            silhouettes = np.frombuffer(lzma.decompress(z["silhouettes_xz"].tobytes()), np.uint8).reshape(shape)
            views = "view_owners" in z.files
            return Library(meta["category"], z["mean"], z["axes"].astype(np.float32), z["embeddings"], silhouettes,
                           blobs, [str(v) for v in z["ids"]], [str(v) for v in z["styles"]], meta["encoder"], meta,
                           z["metric"] if "metric" in z.files else None,
                           z["view_embeddings"] if views else None, z["view_owners"].astype(np.int64) if views else None)
    except (OSError, ValueError, KeyError, lzma.LZMAError) as e:
        if isinstance(e, LibraryError):
            raise
        raise LibraryError(path, "unreadable library (%s)" % e) from None


def fused(similarity, overlap, shape_weight=SHAPE_WEIGHT):
    """The ranking score of embedding similarity and silhouette IoU, each standardised over the library."""
    return _standardised(similarity) + shape_weight * _standardised(overlap)


def _standardised(values):
    return (values - values.mean()) / max(float(values.std()), 1e-9)


def load_checked(path, encoder_id):
    lib = load(path)
    if lib.encoder_id != encoder_id:
        raise LibraryError(path, "built with image features %s, not the loaded encoder's %s; rebuild it with "
                                 "`img2cad library build`" % (lib.encoder_id, encoder_id))
    return lib


def build(records, encoder, category, progress=None, basis=None, views="frontal"):
    """A Library of the records' frontal views and silhouette banks (held-out styles left out);
    views="all" also embeds every other view of each record (the PCA stays the frontal views').
    `basis`: a Library whose embedding space (PCA mean and axes) and learned metric the new one
    takes over instead of its own PCA, so a library grown from more data keeps the distance
    learned for the old one (a metric is learned on one basis and means nothing on another)."""
    kept = [r for r in records if r.category == category and not dataset.is_heldout(r) and r.images]
    if not kept:
        raise ValueError("no %s objects outside the held-out styles to build a library from" % category)
    programs = [r.program() for r in kept]
    vectors, silhouettes, other_vectors, others = [], [], [], []
    for i in range(0, len(kept), EMBED_BATCH):
        batch = kept[i:i + EMBED_BATCH]
        vectors.append(encoder.embed([framed(r) for r in batch]))
        silhouettes.extend(bank.silhouettes(p) for p in programs[i:i + EMBED_BATCH])
        if views == "all":
            more = [(i + k, v) for k, r in enumerate(batch) for v in range(1, len(r.images))]
            if more:
                other_vectors.append(encoder.embed([framed(kept[k], v) for k, v in more]))
                others.extend(more)
        if progress:
            progress(min(i + EMBED_BATCH, len(kept)), len(kept))
    vectors = np.concatenate(vectors).astype(np.float32)
    if basis is None:
        mean = vectors.mean(axis=0)
        _, _, vt = np.linalg.svd(vectors - mean, full_matrices=False)
        axes = vt[:min(PCA_DIMS, len(vt))].astype(np.float16).astype(np.float32)
    else:
        mean, axes = basis.mean, basis.axes
    lib = Library(category, mean, axes, None, np.stack(silhouettes), [], [r.id for r in kept],
                  [r.style for r in kept], encoder.id, {})
    lib.embeddings = lib.project(vectors).astype(np.float16)
    if others:
        lib.view_embeddings = lib.project(np.concatenate(other_vectors)).astype(np.float16)
        lib.view_owners = np.array([k for k, _ in others], np.int64)
    lib.blobs = [zlib.compress(program.dumps(p).encode("utf-8"), 9) for p in programs]
    lib.meta = {"objects": len(kept), "styles": sorted(set(lib.styles)), "other_views": len(others),
                "heldout_styles_excluded": list(dataset.HELDOUT_STYLES.get(category, ()))}
    if basis is not None and basis.metric is not None:
        lib.set_metric(basis.metric)
        lib.meta["metric"] = basis.meta.get("metric", {})
    return lib


def main(args):
    """`img2cad library build --data DIR… --out FILE`."""
    from .features.efficientnet import Encoder

    records = []
    try:
        for root in args.data:
            records.extend(dataset.records(root, "train" if args.split == "train" else None, args.finished))
    except dataset.DatasetError as e:
        print("error: %s" % e, file=sys.stderr)
        return 1
    categories = sorted({r.category for r in records})
    if len(categories) != 1:
        print("error: --data must hold one category, found %s" % (", ".join(categories) or "no objects"),
              file=sys.stderr)
        return 1
    encoder = Encoder(threads=args.threads)
    try:
        basis = None if args.basis is None else load_checked(args.basis, encoder.id)
    except LibraryError as e:
        print("error: --basis %s" % e, file=sys.stderr)
        return 1
    if basis is not None and basis.category != categories[0]:
        print("error: --basis %s: a %s library, not %s" % (args.basis, basis.category, categories[0]), file=sys.stderr)
        return 1
    try:
        lib = build(records, encoder, categories[0],
                    lambda done, total: print("\rembedding and drawing %d/%d" % (done, total), end="", file=sys.stderr),
                    basis, args.views)
    except ValueError as e:
        print("\nerror: %s" % e, file=sys.stderr)
        return 1
    out = args.out or shipped_path(categories[0])
    lib.meta["command"] = ("img2cad library build " + " ".join("--data %s" % d for d in args.data)
                           + " --split %s" % args.split + (" --finished" if args.finished else "")
                           + ("" if basis is None else " --basis %s" % args.basis)
                           + ("" if args.views == "frontal" else " --views %s" % args.views))
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    lib.save(out)
    print("\n%s: %d %s programs (%s)" % (out, len(lib), categories[0], ", ".join(lib.meta["styles"])), file=sys.stderr)
    return 0


def learn_metric(args):
    """`img2cad library metric --library FILE --library-data DIR… --queries DIR…`."""
    from . import library_metric
    from .clitools import Progress, command_line
    from .features.efficientnet import Encoder

    encoder = Encoder(threads=args.threads)
    try:
        lib = load_checked(args.library, encoder.id)
        library_records = [r for root in args.library_data for r in dataset.records(root)]
        queries = [r for root in args.queries for r in dataset.records(root, None, args.finished)]
    except (LibraryError, dataset.DatasetError) as e:
        print("error: %s" % e, file=sys.stderr)
        return 1
    if args.limit:
        queries = queries[:args.limit]
    try:
        bar = None

        def progress(done, total):
            nonlocal bar
            bar = bar or Progress(total, 0, "objects")
            bar.step()

        pairs = library_metric.collect(lib, library_records, queries, encoder, args.seed, progress)
        metric, report = library_metric.learn(pairs, lib.embeddings, steps=args.steps, seed=args.seed)
    except ValueError as e:
        print("error: %s" % e, file=sys.stderr)
        return 1
    lib.set_metric(metric)
    lib.meta["metric"] = dict(report, queries=int(len(pairs["candidates"])), query_views=int(len(pairs["z"])),
                              steps=args.steps, seed=args.seed, rank=int(metric.shape[0]),
                              command=command_line(["img2cad", "library", "metric"], args,
                                                   ("library", "library_data", "queries", "limit", "steps", "seed"),
                                                   ("finished",)))
    out = args.out or args.library
    lib.save(out)
    print("%s: metric learned from %d objects (%d views); validation, CD of the first candidate:"
          % (out, len(pairs["candidates"]), len(pairs["z"])), file=sys.stderr)
    for view, row in sorted(report["views"].items()):
        print("  view %s (%d objects): cosine %.4f, metric %.4f, best candidate %.4f" % (
            view, row["objects"], row["cd_first_by_cosine"], row["cd_first_by_metric"], row["cd_best_candidate"]),
            file=sys.stderr)
    return 0


def add_parser(sub):
    p = sub.add_parser("library", help="the retrieval library of training programs and their image embeddings")
    psub = p.add_subparsers(dest="action", required=True)
    b = psub.add_parser("build", help="embed the frontal views of generated datasets into a library")
    b.add_argument("--data", action="append", required=True, metavar="DIR", help="a generated dataset (repeatable)")
    b.add_argument("--split", default="train", choices=("train", "all"),
                   help="objects to take: the train split (default) or all of a dataset made only for the library")
    b.add_argument("--finished", action="store_true",
                   help="take the finished samples of datasets still being made in shards (no manifest yet)")
    b.add_argument("--out", default=None, metavar="FILE", help="default: the shipped weights/library-<category>.npz")
    b.add_argument("--views", default="frontal", choices=("frontal", "all"),
                   help="embed each program's frontal view (default) or every view its data has")
    b.add_argument("--basis", default=None, metavar="FILE",
                   help="a library of the same category whose embedding space and learned metric to keep "
                        "(growing a library without learning its metric again)")
    b.add_argument("--threads", type=int, default=None)
    b.set_defaults(run=main)
    m = psub.add_parser("metric", help="learn the library's distance from shapes: photos of other objects, from "
                                       "every side, ranked against the library's programs by Chamfer distance")
    m.add_argument("--library", required=True, metavar="FILE", help="the library to give a metric")
    m.add_argument("--library-data", action="append", required=True, metavar="DIR",
                   help="the dataset(s) the library was built from, for its programs' surface points (repeatable)")
    m.add_argument("--queries", action="append", required=True, metavar="DIR",
                   help="a dataset of other objects, every view used (repeatable)")
    m.add_argument("--finished", action="store_true", help="take the finished samples of --queries still being made")
    m.add_argument("--limit", type=int, default=None, help="at most this many query objects")
    m.add_argument("--steps", type=int, default=1500)
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--out", default=None, metavar="FILE", help="default: overwrite --library")
    m.add_argument("--threads", type=int, default=None)
    m.set_defaults(run=learn_metric)
