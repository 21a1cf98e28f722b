"""The structure model's image side as data, per encoder kind (model.ENCODERS): what training
keeps of a dataset view, how a batch of those becomes the model's input (augmented in
training), and how a photo becomes that same input at inference.

- cnn: the view padded to a square and resized to the model's image size (uint8); training
  shifts and recolours the batch.
- efficientnet-lite0: the frozen encoder's s16 and s32 maps. Training reads them from the
  feature cache (features/cache.py) and never runs the encoder. Inference pads the photo to a
  square and runs the encoder, whose own preprocessing (efficientnet.to_tensor) is the one the
  cache was made with: a square view takes exactly the cache's path, and the maps are rounded
  to float16 as the cache stores them. The maps are not augmented (that would need the encoder
  on every step).
"""

import numpy as np


def for_config(cfg):
    """The image side of a ModelConfig's encoder kind."""
    return FeatureInputs() if cfg.encoder == "efficientnet-lite0" else PixelInputs(cfg.image_size)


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


class FeatureInputs:
    """The efficientnet-lite0 model's input: the frozen encoder's maps (model.FeatureMaps). The
    encoder is loaded on the first photo, so training, which reads the cache, never loads it."""

    def __init__(self):
        self._encoder = None

    def of_view(self, record, view):
        from ..features import cache

        arrays = cache.load(record, view)
        return arrays["s16"], arrays["s32"]

    def batch(self, items, generator=None):
        """FeatureMaps of float16 (s16, s32) pairs; `generator` is not used (no augmentation)."""
        import torch

        from .model import FeatureMaps

        return FeatureMaps(*(torch.from_numpy(np.stack([item[k] for item in items])).float() for k in (0, 1)))

    def of_photos(self, images):
        from .model import pad_square

        maps = self.encoder().feature_maps([pad_square(image) for image in images])
        return self.batch([(s16, s32) for s16, s32 in zip(maps["s16"].half().numpy(), maps["s32"].half().numpy())])

    def encoder(self):
        if self._encoder is None:
            from ..features.efficientnet import Encoder

            self._encoder = Encoder()
        return self._encoder
