"""The built-in structure model: an image side that turns the image into feature tokens
and a pre-LayerNorm transformer decoder over the structure tokens that cross-attends to
them. The decoder keeps a key/value cache so that decoding costs one token's work per step.

Two image sides (`ModelConfig.encoder`): "cnn", a small CNN trained from scratch on pixels
(the shipped weights), and "efficientnet-lite0", a small trainable adapter over the frozen
EfficientNet-Lite0's s16 and s32 maps (features/efficientnet.py), which training reads from
the feature cache and inference computes from the photo (stage1/inputs.py, features/adapter.py).
"""

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ..features import efficientnet
from ..features.adapter import FeatureAdapter
from ..images import pad_square


ENCODERS = ("cnn", "efficientnet-lite0")


@dataclass(frozen=True)
class ModelConfig:
    vocab_size: int
    image_size: int = 64
    width: int = 128
    layers: int = 3
    heads: int = 4
    ffn: int = 256
    max_len: int = 512
    dropout: float = 0.1
    encoder: str = "cnn"  # one of ENCODERS; weights from before the choice existed are "cnn"

    def __post_init__(self):
        if self.encoder not in ENCODERS:
            raise ValueError("unknown encoder %r (expected one of: %s)" % (self.encoder, ", ".join(ENCODERS)))
        if self.encoder == "efficientnet-lite0" and self.image_size != efficientnet.SIDE:
            raise ValueError("the efficientnet-lite0 encoder sees %d px images, not %d"
                             % (efficientnet.SIDE, self.image_size))

    def to_dict(self):
        return asdict(self)


def _conv(cin, cout, stride):
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class ImageEncoder(nn.Module):
    """RGB (B, 3, S, S) in [-1, 1] -> (B, (S/8)^2, width) feature tokens with 2-D positions."""

    def __init__(self, cfg):
        super().__init__()
        self.net = nn.Sequential(
            _conv(3, 32, 2), _conv(32, 32, 1),
            _conv(32, 64, 2), _conv(64, 64, 1),
            _conv(64, 128, 2), _conv(128, 128, 1), _conv(128, 128, 1),
            nn.Conv2d(128, cfg.width, 1))
        grid = cfg.image_size // 8
        self.position = nn.Parameter(torch.randn(1, grid * grid, cfg.width) * 0.02)
        self.norm = nn.LayerNorm(cfg.width)

    def forward(self, images):
        features = self.net(images).flatten(2).transpose(1, 2)
        return self.norm(features + self.position)


class Attention(nn.Module):
    def __init__(self, width, heads, dropout):
        super().__init__()
        self.heads, self.dropout = heads, dropout
        self.q = nn.Linear(width, width)
        self.kv = nn.Linear(width, 2 * width)
        self.out = nn.Linear(width, width)

    def _split(self, x):
        b, n, d = x.shape
        return x.view(b, n, self.heads, d // self.heads).transpose(1, 2)

    def keys_values(self, source):
        k, v = self.kv(source).chunk(2, dim=-1)
        return self._split(k), self._split(v)

    def forward(self, x, k, v, causal=False):
        q = self._split(self.q(x))
        y = F.scaled_dot_product_attention(q, k, v, is_causal=causal, dropout_p=self.dropout if self.training else 0.0)
        b, h, n, e = y.shape
        return self.out(y.transpose(1, 2).reshape(b, n, h * e))


class DecoderLayer(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        w = cfg.width
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(w), nn.LayerNorm(w), nn.LayerNorm(w)
        self.self_attn = Attention(w, cfg.heads, cfg.dropout)
        self.cross_attn = Attention(w, cfg.heads, cfg.dropout)
        self.ffn = nn.Sequential(nn.Linear(w, cfg.ffn), nn.GELU(), nn.Linear(cfg.ffn, w))
        self.drop = nn.Dropout(cfg.dropout)

    def forward(self, x, memory_kv, cache=None):
        """Whole sequences (cache None, causal), or one new token per row appended to `cache`."""
        h = self.norm1(x)
        k, v = self.self_attn.keys_values(h)
        if cache is not None:
            if cache:
                k, v = torch.cat([cache[0], k], 2), torch.cat([cache[1], v], 2)
            cache[:] = [k, v]
        x = x + self.drop(self.self_attn(h, k, v, causal=cache is None))
        x = x + self.drop(self.cross_attn(self.norm2(x), *memory_kv))
        return x + self.drop(self.ffn(self.norm3(x)))


class StructureModel(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        self.cfg = cfg
        self.encoder = ImageEncoder(cfg) if cfg.encoder == "cnn" else FeatureAdapter(cfg.width)
        self.embed = nn.Embedding(cfg.vocab_size, cfg.width)
        self.position = nn.Parameter(torch.randn(1, cfg.max_len, cfg.width) * 0.02)
        self.layers = nn.ModuleList(DecoderLayer(cfg) for _ in range(cfg.layers))
        self.norm = nn.LayerNorm(cfg.width)
        self.head = nn.Linear(cfg.width, cfg.vocab_size)

    def memory(self, inputs):
        """Per layer the cross-attention keys and values of the image tokens. `inputs`: pixels
        (B, 3, S, S) for the cnn encoder, features.adapter.FeatureMaps for efficientnet-lite0
        (stage1/inputs.py)."""
        features = self.encoder(inputs)
        return [layer.cross_attn.keys_values(features) for layer in self.layers]

    def forward(self, inputs, tokens):
        """Teacher-forced logits (B, T, V) for next-token prediction of `tokens` (B, T)."""
        memory = self.memory(inputs)
        x = self.embed(tokens) + self.position[:, :tokens.shape[1]]
        for layer, kv in zip(self.layers, memory):
            x = layer(x, kv)
        return self.head(self.norm(x))

    def step(self, token, position, memory, caches):
        """Log-probabilities (B, V) of the token after `token` (B,) at `position`."""
        x = self.embed(token)[:, None] + self.position[:, position:position + 1]
        for layer, kv, cache in zip(self.layers, memory, caches):
            x = layer(x, kv, cache)
        return F.log_softmax(self.head(self.norm(x))[:, 0].float(), dim=-1)


def select_rows(memory, caches, rows):
    """Keep (or repeat) batch rows of a decoding state, e.g. for beam search."""
    memory = [(k[rows], v[rows]) for k, v in memory]
    for cache in caches:
        cache[:] = [t[rows] for t in cache]
    return memory


def fit_image(image, size):
    """An H x W x 3 uint8 RGB image -> size x size uint8: padded to a square, then resized."""
    import cv2

    image = pad_square(image)
    return cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA) if image.shape[0] != size else image


def to_tensor(batch):
    """(B, S, S, 3) uint8 array or tensor -> (B, 3, S, S) float in [-1, 1]."""
    return torch.as_tensor(batch).permute(0, 3, 1, 2).float().div_(127.5).sub_(1.0)


def parameter_count(model):
    return sum(p.numel() for p in model.parameters())

