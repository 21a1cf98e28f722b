"""Image encoders behind one interface: `encoder(images) -> tokens [B, N, width]`.

For the pixel encoders `images` are float tensors [B, 3, S, S] in [0, 1] at the encoder's
size (PIXEL_SIZES). The built-in CNN is trained from scratch with the assembler
(CPU-friendly); DINOv2 is loaded from a local folder through transformers and frozen, as in
the paper; its patch tokens (no CLS) are projected to the model width. "efficientnet-lite0"
takes the frozen EfficientNet-Lite0's maps (features.adapter.FeatureMaps), which training
reads from the feature cache: its only trainable part is the shared adapter
(features.adapter.FeatureAdapter), 245 tokens from the s16 and s32 maps.
"""

import torch
from torch import nn

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
KINDS = ("cnn", "dinov2", "efficientnet-lite0")
PIXEL_SIZES = {"cnn": 128, "dinov2": 224}


class ConvEncoder(nn.Module):
    """Four stride-2 conv stages: a 128-pixel image gives an 8 x 8 grid of tokens."""

    def __init__(self, width, size=PIXEL_SIZES["cnn"], channels=(32, 64, 96)):
        super().__init__()
        self.size = size
        layers, c_in = [], 3
        for c in tuple(channels) + (width,):
            layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1), nn.GroupNorm(8, c), nn.SiLU(),
                       nn.Conv2d(c, c, 3, padding=1), nn.GroupNorm(8, c), nn.SiLU()]
            c_in = c
        self.net = nn.Sequential(*layers)
        grid = size // 16
        self.position = nn.Parameter(torch.randn(1, grid * grid, width) * 0.02)

    def forward(self, images):
        x = self.net(images * 2.0 - 1.0)
        return x.flatten(2).transpose(1, 2) + self.position


class DinoEncoder(nn.Module):
    """A frozen DINOv2 from a local transformers folder (config.json + weights)."""

    def __init__(self, width, folder, size=PIXEL_SIZES["dinov2"]):
        super().__init__()
        from transformers import Dinov2Model

        self.size = size
        self.folder = folder
        self.backbone = Dinov2Model.from_pretrained(folder, local_files_only=True)
        self.backbone.requires_grad_(False)
        self.backbone.eval()
        self.project = nn.Linear(self.backbone.config.hidden_size, width)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def train(self, mode=True):
        super().train(mode)
        self.backbone.eval()  # frozen: no dropout, ever
        return self

    def forward(self, images):
        with torch.no_grad():
            hidden = self.backbone(pixel_values=(images - self.mean) / self.std).last_hidden_state
        return self.project(hidden[:, 1:])


def make_encoder(kind, width, folder=None):
    if kind == "cnn":
        return ConvEncoder(width)
    if kind == "dinov2":
        if not folder:
            raise ValueError("the dinov2 image encoder needs a local folder with its config.json and weights")
        return DinoEncoder(width, folder)
    if kind == "efficientnet-lite0":
        from ..features.adapter import FeatureAdapter

        return FeatureAdapter(width)
    raise ValueError("unknown image encoder %r (expected one of: %s)" % (kind, ", ".join(KINDS)))
