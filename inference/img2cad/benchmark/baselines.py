"""The two baselines every model change must beat, both built from TRAINING programs only.

Retrieval: the image's embedding (of the view framed as pre-processing frames a photo) is the
built-in stage-1 image encoder's feature map of the picture (the CNN tokens, averaged over 2 x 2 token blocks, flattened and L2-normalised); the
answer is the training program (of the asked category) whose frontal render has the most
similar embedding (cosine), returned as it is stored, i.e. in the object frame.

Mean template: the category's most frequent training structure (ties: the first structure
text in sorted order); every number of the programs that have it averaged (they share one
layout, so the averaging is position by position); if that mean does not validate and build,
the member nearest to the mean (the medoid) is the template. One program per category,
whatever the image.
"""

from collections import Counter

import numpy as np

from freecad_img2cad import program, structure

from .. import scoring
from ..library import framed

EMBED_BATCH = 64


class Embedder:
    """Images -> unit vectors from the stage-1 predictor's image encoder."""

    def __init__(self, predictor):
        self.predictor = predictor

    def __call__(self, images):
        import torch

        out = []
        with torch.no_grad():
            for i in range(0, len(images), EMBED_BATCH):
                tokens = self.predictor.model.encoder(self.predictor.tensor(images[i:i + EMBED_BATCH]))
                b, t, w = tokens.shape
                side = int(round(t ** 0.5))
                grid = tokens.reshape(b, side // 2, 2, side // 2, 2, w).mean(dim=(2, 4)) if side % 2 == 0 else tokens
                out.append(grid.reshape(b, -1).float().numpy())
        vectors = np.concatenate(out)
        return vectors / np.maximum(np.linalg.norm(vectors, axis=1, keepdims=True), 1e-12)


class Retrieval:
    """Nearest training program by image embedding; picklable (plain arrays and file paths)."""

    def __init__(self, embeddings, program_paths, ids):
        self.embeddings = embeddings.astype(np.float32)
        self.program_paths = tuple(program_paths)
        self.ids = tuple(ids)

    @classmethod
    def build(cls, train_records, embed):
        if not train_records:
            raise ValueError("retrieval needs training objects, found none")
        return cls(embed([framed(r) for r in train_records]), [r.program_path for r in train_records],
                   [r.id for r in train_records])

    def nearest(self, vector, k=1):
        """[(program, id of the training object it came from)] of the k nearest, nearest first."""
        order = np.argsort(-(self.embeddings @ vector), kind="stable")[:k]
        return [(program.load(self.program_paths[i]), self.ids[i]) for i in order]


def _mean_tree(trees):
    """Position-by-position mean of JSON trees of one layout; equal leaves are kept as they are."""
    first = trees[0]
    if isinstance(first, dict):
        return {k: _mean_tree([t[k] for t in trees]) for k in first}
    if isinstance(first, list):
        return [_mean_tree([t[i] for t in trees]) for i in range(len(first))]
    if all(t == first for t in trees):
        return first
    if isinstance(first, (int, float)) and not isinstance(first, bool):
        return float(np.mean(trees))
    raise ValueError("programs of one structure differ in a non-numeric field: %r" % (trees[:2],))


def _numbers(tree):
    if isinstance(tree, dict):
        return [x for k in sorted(tree) for x in _numbers(tree[k])]
    if isinstance(tree, list):
        return [x for t in tree for x in _numbers(t)]
    return [float(tree)] if isinstance(tree, (int, float)) and not isinstance(tree, bool) else []


def mean_template(programs):
    """(template program, note dict) of a category's training programs."""
    if not programs:
        raise ValueError("the mean template needs training programs, found none")
    texts = [structure.to_text(structure.structure_of(p)) for p in programs]
    counts = Counter(texts)
    mode = min(counts, key=lambda t: (-counts[t], t))
    members = [program.to_dict(program.Program(p.category, p.parts, p.symmetry, {}))
               for p, t in zip(programs, texts) if t == mode]
    mean = _mean_tree(members)
    note = {"structure_members": len(members), "training_programs": len(programs), "source": "mean"}
    try:
        prog = program.from_dict(mean)
        scoring.mesh_of(prog)
        return prog, note
    except (program.ProgramError, ValueError) as e:
        target = np.array(_numbers(mean))
        nearest = min(range(len(members)), key=lambda i: float(np.sum((np.array(_numbers(members[i])) - target) ** 2)))
        return program.from_dict(members[nearest]), dict(note, source="medoid", mean_failed=str(e))
