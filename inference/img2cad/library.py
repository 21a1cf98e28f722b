"""The retrieval library: training programs of one category with the frozen image embedding
of their frontal render, shipped small, so a photo's nearest programs are candidates.

One `.npz` per category in weights/: the embeddings of the frontal views framed as
pre-processing frames a photo (float16, L2-normalised, projected onto
the library's first PCA_DIMS principal axes of the frozen encoder's pooled features, the
projection stored with them), every program as zlib-compressed JSON, the object ids and
styles, and the encoder's weights id (a library built with other features is refused).
Held-out styles (data.dataset.HELDOUT_STYLES) are never put in, so the benchmark's
held-out split stays unseen. `img2cad library build` makes one from generated datasets.
"""

import json
import os
import sys
import zlib

import numpy as np

from freecad_img2cad import program

from .data import dataset

FORMAT = "img2cad-library"
VERSION = 1
PCA_DIMS = 256
WEIGHTS_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "weights")
EMBED_BATCH = 32


def framed(record):
    """A record's frontal view cropped and scaled the way pre-processing frames a user's photo
    (its exact mask gives the crop), so stored and queried embeddings see the object alike."""
    from .server import preprocess

    return preprocess.prepare(record.image(0), record.mask(0)).image


class LibraryError(ValueError):
    def __init__(self, path, reason):
        self.path, self.reason = path, reason
        super().__init__("%s: %s" % (path, reason))


def shipped_path(category):
    return os.path.join(WEIGHTS_DIR, "library-%s.npz" % category)


class Library:
    def __init__(self, category, mean, axes, embeddings, blobs, ids, styles, encoder_id, meta):
        self.category, self.mean, self.axes = category, mean, axes
        self.embeddings, self.blobs, self.ids, self.styles = embeddings, blobs, ids, styles
        self.encoder_id, self.meta = encoder_id, meta

    def __len__(self):
        return len(self.ids)

    def project(self, vectors):
        """Encoder embeddings (N, D) -> unit vectors in the library's space."""
        z = (np.asarray(vectors, np.float32) - self.mean) @ self.axes.T
        return z / np.maximum(np.linalg.norm(z, axis=1, keepdims=True), 1e-12)

    def nearest(self, vector, k=1):
        """[(program, object id, cosine similarity)] of the k nearest programs, nearest first."""
        similarity = self.embeddings.astype(np.float32) @ self.project(vector[None])[0]
        order = np.argsort(-similarity, kind="stable")[:k]
        return [(self.program(i), self.ids[i], float(similarity[i])) for i in order]

    def program(self, i):
        prog = program.loads(zlib.decompress(self.blobs[i]).decode("utf-8"), "%s[%s]" % (self.category, self.ids[i]))
        return program.Program(prog.category, prog.parts, prog.symmetry,
                               {"candidate": {"source": "library", "id": self.ids[i]}})

    def save(self, path):
        offsets = np.cumsum([0] + [len(b) for b in self.blobs]).astype(np.int64)
        tmp = path + ".tmp.npz"
        np.savez_compressed(tmp, mean=self.mean.astype(np.float32), axes=self.axes.astype(np.float16),
                            embeddings=self.embeddings.astype(np.float16),
                            blob=np.frombuffer(b"".join(self.blobs), np.uint8), offsets=offsets,
                            ids=np.array(self.ids), styles=np.array(self.styles),
                            meta=np.array(json.dumps(dict(self.meta, format=FORMAT, version=VERSION,
                                                          category=self.category, encoder=self.encoder_id))))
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
            return Library(meta["category"], z["mean"], z["axes"].astype(np.float32), z["embeddings"], blobs,
                           [str(v) for v in z["ids"]], [str(v) for v in z["styles"]], meta["encoder"], meta)
    except (OSError, ValueError, KeyError) as e:
        if isinstance(e, LibraryError):
            raise
        raise LibraryError(path, "unreadable library (%s)" % e) from None


def load_checked(path, encoder_id):
    lib = load(path)
    if lib.encoder_id != encoder_id:
        raise LibraryError(path, "built with image features %s, not the loaded encoder's %s; rebuild it with "
                                 "`img2cad library build`" % (lib.encoder_id, encoder_id))
    return lib


def build(records, encoder, category, progress=None):
    """A Library of the records' frontal views (held-out styles left out)."""
    kept = [r for r in records if r.category == category and not dataset.is_heldout(r) and r.images]
    if not kept:
        raise ValueError("no %s objects outside the held-out styles to build a library from" % category)
    vectors = []
    for i in range(0, len(kept), EMBED_BATCH):
        vectors.append(encoder.embed([framed(r) for r in kept[i:i + EMBED_BATCH]]))
        if progress:
            progress(min(i + EMBED_BATCH, len(kept)), len(kept))
    vectors = np.concatenate(vectors).astype(np.float32)
    mean = vectors.mean(axis=0)
    _, _, vt = np.linalg.svd(vectors - mean, full_matrices=False)
    axes = vt[:min(PCA_DIMS, len(vt))].astype(np.float16).astype(np.float32)
    lib = Library(category, mean, axes, None, [], [r.id for r in kept], [r.style for r in kept], encoder.id, {})
    lib.embeddings = lib.project(vectors).astype(np.float16)
    lib.blobs = [zlib.compress(program.dumps(r.program()).encode("utf-8"), 9) for r in kept]
    lib.meta = {"objects": len(kept), "styles": sorted(set(lib.styles)),
                "heldout_styles_excluded": list(dataset.HELDOUT_STYLES.get(category, ()))}
    return lib


def main(args):
    """`img2cad library build --data DIR… --out FILE`."""
    from .features.efficientnet import Encoder

    records = []
    try:
        for root in args.data:
            records.extend(dataset.records(root, "train" if args.split == "train" else None))
    except dataset.DatasetError as e:
        print("error: %s" % e, file=sys.stderr)
        return 1
    categories = sorted({r.category for r in records})
    if len(categories) != 1:
        print("error: --data must hold one category, found %s" % (", ".join(categories) or "no objects"),
              file=sys.stderr)
        return 1
    try:
        lib = build(records, Encoder(threads=args.threads), categories[0],
                    lambda done, total: print("\rembedding %d/%d" % (done, total), end="", file=sys.stderr))
    except ValueError as e:
        print("\nerror: %s" % e, file=sys.stderr)
        return 1
    out = args.out or shipped_path(categories[0])
    lib.meta["command"] = "img2cad library build " + " ".join("--data %s" % d for d in args.data) + " --split %s" % args.split
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    lib.save(out)
    print("\n%s: %d %s programs (%s)" % (out, len(lib), categories[0], ", ".join(lib.meta["styles"])), file=sys.stderr)
    return 0


def add_parser(sub):
    p = sub.add_parser("library", help="the retrieval library of training programs and their image embeddings")
    psub = p.add_subparsers(dest="action", required=True)
    b = psub.add_parser("build", help="embed the frontal views of generated datasets into a library")
    b.add_argument("--data", action="append", required=True, metavar="DIR", help="a generated dataset (repeatable)")
    b.add_argument("--split", default="train", choices=("train", "all"),
                   help="objects to take: the train split (default) or all of a dataset made only for the library")
    b.add_argument("--out", default=None, metavar="FILE", help="default: the shipped weights/library-<category>.npz")
    b.add_argument("--threads", type=int, default=None)
    p.set_defaults(run=main)
