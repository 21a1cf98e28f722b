"""Training examples (image input, structure template, row values) and their padded batches."""

import os
from dataclasses import dataclass

import numpy as np
import torch

from freecad_img2cad import program, structure

from . import encoding
from .model import Batch


@dataclass(frozen=True)
class Example:
    id: str
    image: object  # the frontal view as its image side keeps it (inputs.py): [S, S, 3] uint8, or cached maps
    template: encoding.Template
    values: np.ndarray  # [P, R, ARGS] millimetres
    structure: structure.Structure


def from_record(record, side):
    prog = record.program()
    struct = structure.structure_of(prog)
    return Example(record.id, side.of_view(record, 0), encoding.template(struct), encoding.encode(prog), struct)


def load_split(root, split, category, side, styles="all"):
    """Every example of one split of a generated dataset (`img2cad data generate`) in a style
    selection (data.dataset.wanted_style), its image input `side`'s (inputs.py). A features side
    whose cache is missing or stale is a CacheError naming the dataset folder."""
    from ..data import dataset
    from ..features import cache

    try:
        out = [from_record(r, side) for r in dataset.records(root, split)
               if r.category == category and dataset.wanted_style(r, styles)]
    except cache.CacheError as e:
        raise cache.CacheError(root, "the feature cache of this dataset is not usable (%s: %s)"
                               % (os.path.relpath(e.path, root), e.reason)) from None
    if not out:
        raise dataset.DatasetError(root, "no %s samples of category %s%s" % (
            split, category, "" if styles == "all" else " in the %s styles" % styles))
    return out


def collate(templates, values, images):
    """A padded Batch from templates, standardised values [P, R, A] (or None) and the batch's image
    input (one row per template: inputs.py's `batch` or `of_photos`)."""
    P = max(t.commands.shape[0] for t in templates)
    R = max(t.commands.shape[1] for t in templates)
    B = len(templates)
    commands = np.zeros((B, P, R), dtype=np.int64)
    mask = np.zeros((B, P, R, encoding.ARGS), dtype=bool)
    labels = np.zeros((B, P), dtype=np.int64)
    instances = np.zeros((B, P), dtype=np.int64)
    vals = np.zeros((B, P, R, encoding.ARGS), dtype=np.float32)
    for b, t in enumerate(templates):
        p, r = t.commands.shape
        commands[b, :p, :r] = t.commands
        mask[b, :p, :r] = t.mask
        labels[b, :p] = t.labels
        instances[b, :p] = t.instances
        if values is not None:
            vals[b, :p, :r] = values[b]
    return Batch(images, torch.from_numpy(commands), torch.from_numpy(mask), torch.from_numpy(labels),
                 torch.from_numpy(instances), torch.from_numpy(vals))


def batch_of(examples, standardiser, side, rng=None):
    """The Batch of training examples; `rng` (a numpy Generator) augments the images (training)."""
    return collate([e.template for e in examples], [standardiser.forward(e.template, e.values) for e in examples],
                   side.batch([e.image for e in examples], rng))


def check_category(category):
    if category not in program.CATEGORIES:
        raise ValueError("unknown category %r (expected one of: %s)" % (category, ", ".join(program.CATEGORIES)))
