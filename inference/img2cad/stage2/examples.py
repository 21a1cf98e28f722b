"""Training examples (image, structure template, row values) and their padded batches."""

from dataclasses import dataclass

import numpy as np
import torch

from freecad_img2cad import program, structure

from . import encoding
from .model import Batch

AUGMENT_P = 0.5


@dataclass(frozen=True)
class Example:
    id: str
    image: np.ndarray  # [S, S, 3] uint8
    template: encoding.Template
    values: np.ndarray  # [P, R, ARGS] millimetres
    structure: structure.Structure


def square_image(image, size):
    """HxWx3 uint8 -> size x size x 3 uint8: padded to a square with its corner colour, resized."""
    from PIL import Image

    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError("the image must be an HxWx3 uint8 RGB array, got %s %s" % (image.dtype, image.shape))
    h, w = image.shape[:2]
    if h != w:
        side = max(h, w)
        canvas = np.empty((side, side, 3), dtype=np.uint8)
        canvas[:] = image[0, 0]
        canvas[(side - h) // 2:(side - h) // 2 + h, (side - w) // 2:(side - w) // 2 + w] = image
        image = canvas
    if image.shape[0] != size:
        image = np.asarray(Image.fromarray(image).resize((size, size), Image.BILINEAR))
    return image


def from_record(record, size):
    prog = record.program()
    struct = structure.structure_of(prog)
    return Example(record.id, square_image(record.image(0), size), encoding.template(struct), encoding.encode(prog),
                   struct)


def load_split(root, split, category, size):
    """Every example of one split of a generated dataset (`img2cad data generate`)."""
    from ..data import dataset

    out = [from_record(r, size) for r in dataset.records(root, split) if r.category == category]
    if not out:
        raise dataset.DatasetError(root, "no %s samples of category %s" % (split, category))
    return out


def collate(templates, values, images):
    """A padded Batch from templates, standardised values [P, R, A] (or None) and uint8 images."""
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
    imgs = torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float() / 255.0
    return Batch(imgs, torch.from_numpy(commands), torch.from_numpy(mask), torch.from_numpy(labels),
                 torch.from_numpy(instances), torch.from_numpy(vals))


def batch_of(examples, standardiser):
    return collate([e.template for e in examples], [standardiser.forward(e.template, e.values) for e in examples],
                   [e.image for e in examples])


def augment(images, rng):
    """With probability AUGMENT_P, one random shift and scale for the whole batch (grey fill)."""
    if rng.random() >= AUGMENT_P:
        return images
    B, C, S, _ = images.shape
    scale = float(rng.uniform(0.85, 1.15))
    shift = rng.uniform(-0.1, 0.1, size=2)
    theta = torch.tensor([[1.0 / scale, 0.0, shift[0]], [0.0, 1.0 / scale, shift[1]]], dtype=images.dtype)
    grid = torch.nn.functional.affine_grid(theta.expand(B, 2, 3), list(images.shape), align_corners=False)
    out = torch.nn.functional.grid_sample(images - 0.5, grid, padding_mode="zeros", align_corners=False)
    return out + 0.5


def check_category(category):
    if category not in program.CATEGORIES:
        raise ValueError("unknown category %r (expected one of: %s)" % (category, ", ".join(program.CATEGORIES)))
