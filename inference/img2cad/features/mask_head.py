"""A small object-mask head on the frozen EfficientNet-Lite0: the photo's silhouette for
render-and-compare, where GrabCut seeded from the border fails on rooms and clutter.

The encoder stays frozen (its features are computed once per training image); only a light
U-Net-style decoder is trained: 1x1 convolutions bring the stride 4/8/16/32 maps to WIDTH
channels, each coarser map is upsampled and added to the next finer one and smoothed by a 3x3
convolution, and the stride-4 result gives one logit per pixel, upsampled bilinearly to the
input size. Generated renders come with exact masks, so they are the training data.
"""

import hashlib
import json
import os
import threading

import cv2
import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from .. import weightfiles
from ..weightfiles import WeightsError
from . import efficientnet

FORMAT = "img2cad-mask-head"
NAME = "mask-head"
DEFAULT_STEM = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "weights", NAME)
# The encoder stages whose last block gives the stride 4, 8, 16 and 32 maps, and their channels.
TAPS = {"s4": (1, 24), "s8": (2, 40), "s16": (4, 112), "s32": (6, 320)}
WIDTH = 32


def encoder_maps(net, batch):
    """{"s4", "s8", "s16", "s32"}: the frozen encoder's maps of an encoder input batch."""
    ends = {net.stage_ends[stage]: name for name, (stage, _) in TAPS.items()}
    out = {}
    with torch.inference_mode():
        x = F.relu6(net._bn0(net._conv_stem(batch)))
        for i, block in enumerate(net._blocks[:max(ends) + 1]):
            x = block(x)
            if i in ends:
                out[ends[i]] = x
    return out


def _smooth(width):
    return nn.Sequential(nn.Conv2d(width, width, 3, padding=1, bias=False), nn.BatchNorm2d(width), nn.ReLU(inplace=True))


class Decoder(nn.Module):
    """Encoder maps -> (N, 1, 4h, 4w) mask logits at the encoder's input size."""

    def __init__(self, width=WIDTH):
        super().__init__()
        self.lateral = nn.ModuleDict({name: nn.Conv2d(channels, width, 1) for name, (_, channels) in TAPS.items()})
        self.smooth = nn.ModuleDict({name: _smooth(width) for name in ("s16", "s8", "s4")})
        self.out = nn.Conv2d(width, 1, 3, padding=1)

    def forward(self, maps):
        x = self.lateral["s32"](maps["s32"])
        for name in ("s16", "s8", "s4"):
            finer = self.lateral[name](maps[name])
            x = self.smooth[name](finer + F.interpolate(x, size=finer.shape[-2:], mode="bilinear", align_corners=False))
        logits = self.out(x)
        return F.interpolate(logits, scale_factor=4, mode="bilinear", align_corners=False)


def config_hash(model):
    return hashlib.sha256(json.dumps(model, sort_keys=True).encode("utf-8")).hexdigest()


def paths(stem):
    """(json path, safetensors path) of a weights stem; a path ending in either suffix works too."""
    for suffix in (".json", ".safetensors"):
        if stem.endswith(suffix):
            stem = stem[:-len(suffix)]
    return stem + ".json", stem + ".safetensors"


class MaskPredictor:
    """The encoder and the trained decoder; `predict(rgb)` gives the object probability per pixel."""

    def __init__(self, decoder, meta, weights_id, encoder=None):
        self.decoder, self.meta, self.id = decoder.eval(), meta, weights_id
        self.encoder = encoder or efficientnet.Encoder()
        self._lock = threading.Lock()

    def predict(self, rgb):
        """(H, W) float32 probability that each pixel of an HxWx3 uint8 RGB photo is the object.
        The photo is stretched to the encoder's square input and the result stretched back."""
        height, width = rgb.shape[:2]
        batch = efficientnet.to_tensor([rgb]).contiguous(memory_format=torch.channels_last)
        with self._lock, torch.inference_mode():
            probability = torch.sigmoid(self.decoder(encoder_maps(self.encoder.net, batch)))[0, 0].numpy()
        return cv2.resize(probability, (width, height), interpolation=cv2.INTER_LINEAR).clip(0.0, 1.0)


def load(path=None, encoder=None):
    """The MaskPredictor of a weights stem (default: the shipped weights). Missing, corrupt or
    mismatched files raise WeightsError naming the file."""
    meta_path, tensor_path = paths(path or DEFAULT_STEM)
    meta = weightfiles.read_metadata(meta_path, tensor_path, FORMAT,
                                     "missing mask-head weights (train them with `img2cad train mask`)")
    model = meta.get("model")
    if not isinstance(model, dict) or meta.get("encoder") != efficientnet.WEIGHTS_ID:
        raise WeightsError(meta_path, "mask-head metadata lacks the model config or was trained on another encoder "
                                      "(%r, expected %r)" % (meta.get("encoder"), efficientnet.WEIGHTS_ID))
    state, _ = weightfiles.read_tensors(tensor_path)
    decoder = Decoder(width=int(model.get("width", WIDTH)))
    try:
        decoder.load_state_dict(state, strict=True)
    except RuntimeError as e:
        raise WeightsError(tensor_path, "tensors do not fit the mask head (%s)" % str(e).splitlines()[0]) from None
    return MaskPredictor(decoder, meta, weightfiles.weights_id(NAME, config_hash(model), tensor_path), encoder)
