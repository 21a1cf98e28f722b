"""The TrAssembler's image side as data, per image encoder kind (encoders.KINDS): what a training
example keeps of its record's frontal view, how a batch of those becomes the model's input
(augmented in training), and how a photo becomes that same input at inference.

- cnn, dinov2: the view padded to a square and resized to the encoder's size (uint8); training
  shifts and scales a batch.
- efficientnet-lite0: the frozen encoder's s16 and s32 maps, read from the feature cache in
  training and computed from the photo at inference (features/adapter.FeatureInputs, shared
  with stage 1).
"""

import numpy as np
import torch

from .encoders import PIXEL_SIZES

AUGMENT_P = 0.5


def for_config(config, encoder=None):
    """The image side of a ModelConfig; `encoder`: an efficientnet.Encoder already loaded, for
    the efficientnet-lite0 kind (the others ignore it)."""
    if config.image_encoder == "efficientnet-lite0":
        from ..features.adapter import FeatureInputs

        return FeatureInputs(encoder)
    return PixelInputs(PIXEL_SIZES[config.image_encoder])


class PixelInputs:
    """A pixel encoder's input: the frontal view at `size`."""

    def __init__(self, size):
        self.size = size

    def of_view(self, record, view):
        return square_image(record.image(view), self.size)

    def batch(self, items, rng=None):
        """[B, 3, S, S] float in [0, 1]; augmented (`augment`) when a numpy Generator is given (training)."""
        images = torch.from_numpy(np.stack(items)).permute(0, 3, 1, 2).float() / 255.0
        return images if rng is None else augment(images, rng)

    def of_photos(self, images):
        return self.batch([square_image(image, self.size) for image in images])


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
