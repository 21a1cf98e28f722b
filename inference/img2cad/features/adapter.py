"""The frozen encoder's maps as a model's image side, shared by stage 1 and stage 2: the batch
type, the small trainable adapter that turns the maps into cross-attention tokens, and how a
model's input is made from the feature cache (training) or from a photo (inference).

Training reads the maps from the cache (cache.py) and never runs the encoder. Inference pads
the photo to a square and runs the encoder, whose own preprocessing (efficientnet.to_tensor) is
the one the cache was made with: a square view takes exactly the cache's path, and the maps
are rounded to float16 as the cache stores them. The maps are not augmented (that would need
the encoder on every step).
"""

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from . import efficientnet


@dataclass(frozen=True)
class FeatureMaps:
    """A batch of the frozen encoder's maps. Rows are selected like a tensor's (`maps[rows]`), so
    batching, repeating and data-parallel sharing treat it as one."""

    s16: torch.Tensor  # (B, 112, 14, 14)
    s32: torch.Tensor  # (B, 320, 7, 7)

    def __getitem__(self, rows):
        return FeatureMaps(self.s16[rows], self.s32[rows])

    def __len__(self):
        return len(self.s16)

    def to(self, device):
        return FeatureMaps(self.s16.to(device), self.s32.to(device))


class FeatureAdapter(nn.Module):
    """FeatureMaps -> (B, 14*14 + 7*7, width) tokens: a 1x1 projection per scale to the model
    width, learned 2-D positions per scale, one LayerNorm. The only trainable image side of a
    model on these features: the encoder itself stays frozen (and out of the weights file)."""

    def __init__(self, width):
        super().__init__()
        channels16, channels32 = efficientnet.STAGES[efficientnet.S16_STAGE][4], efficientnet.STAGES[-1][4]
        self.project16 = nn.Conv2d(channels16, width, 1)
        self.project32 = nn.Conv2d(channels32, width, 1)
        self.position16 = nn.Parameter(torch.randn(1, (efficientnet.SIDE // 16) ** 2, width) * 0.02)
        self.position32 = nn.Parameter(torch.randn(1, (efficientnet.SIDE // 32) ** 2, width) * 0.02)
        self.norm = nn.LayerNorm(width)

    def forward(self, maps):
        s16 = self.project16(maps.s16).flatten(2).transpose(1, 2) + self.position16
        s32 = self.project32(maps.s32).flatten(2).transpose(1, 2) + self.position32
        return self.norm(torch.cat([s16, s32], 1))


class FeatureInputs:
    """A features model's input: what training keeps of a dataset view (its cached maps), a
    batch of those, and the same batch made from photos. `encoder`: an efficientnet.Encoder
    already loaded (a process needs only one); without it, one is loaded on the first photo,
    so training, which reads the cache, never loads it."""

    def __init__(self, encoder=None):
        self._encoder = encoder

    def of_view(self, record, view):
        """The float16 (s16, s32) maps cached for one view of a dataset record."""
        from . import cache

        arrays = cache.load(record, view)
        return arrays["s16"], arrays["s32"]

    def batch(self, items, generator=None):
        """FeatureMaps of float16 (s16, s32) pairs; `generator` is not used (no augmentation)."""
        return FeatureMaps(*(torch.from_numpy(np.stack([item[k] for item in items])).float() for k in (0, 1)))

    def of_photos(self, images):
        from ..images import pad_square

        maps = self.encoder().feature_maps([pad_square(image) for image in images])
        return self.batch([(s16, s32) for s16, s32 in zip(maps["s16"].half().numpy(), maps["s32"].half().numpy())])

    def encoder(self):
        if self._encoder is None:
            self._encoder = efficientnet.Encoder()
        return self._encoder
