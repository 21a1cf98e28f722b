"""The structure model's image side as data, per encoder kind (model.ENCODERS): what training
keeps of a dataset view, how a batch of those becomes the model's input (augmented in
training), and how a photo becomes that same input at inference.

- cnn: the view padded to a square and resized to the model's image size (uint8); training
  shifts and recolours the batch.
- efficientnet-lite0: the frozen encoder's s16 and s32 maps, read from the feature cache in
  training and computed from the photo at inference (features/adapter.FeatureInputs, which
  stage 2 shares).
"""

import numpy as np


def for_config(cfg):
    """The image side of a ModelConfig's encoder kind."""
    if cfg.encoder == "efficientnet-lite0":
        from ..features.adapter import FeatureInputs

        return FeatureInputs()
    return PixelInputs(cfg.image_size)


def augment(x, generator):
    """Random shift (replicate padding, up to 1/16 of the side), contrast, brightness and colour gains."""
    import torch
    import torch.nn.functional as F

    b, _, s, _ = x.shape
    m = max(1, s // 16)
    padded = F.pad(x, (m, m, m, m), mode="replicate")
    offsets = torch.randint(0, 2 * m + 1, (b, 2), generator=generator)
    x = torch.stack([padded[i, :, dy:dy + s, dx:dx + s] for i, (dy, dx) in enumerate(offsets.tolist())])
    contrast = 1.0 + 0.4 * (torch.rand(b, 1, 1, 1, generator=generator) - 0.5)
    gains = 1.0 + 0.2 * (torch.rand(b, 3, 1, 1, generator=generator) - 0.5)
    brightness = 0.3 * (torch.rand(b, 1, 1, 1, generator=generator) - 0.5)
    return (x * contrast * gains + brightness).clamp_(-1.0, 1.0)


class PixelInputs:
    """The cnn encoder's input: pixels at `size`."""

    def __init__(self, size):
        self.size = size

    def of_view(self, record, view):
        from .model import fit_image

        return fit_image(record.image(view), self.size)

    def batch(self, items, generator=None):
        """(B, 3, S, S) in [-1, 1]; augmented when a torch generator is given (training)."""
        from .model import to_tensor

        x = to_tensor(np.stack(items))
        return x if generator is None else augment(x, generator)

    def of_photos(self, images):
        from .model import fit_image

        return self.batch([fit_image(image, self.size) for image in images])
