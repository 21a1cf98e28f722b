"""Stage 1's one interface: an image in, ranked structure predictions out.

`load_predictor("builtin")` is the default (offline, CPU, shipped weights); the VLM
and Ollama backends implement the same `StructurePredictor.predict`. The built-in
model decodes under the token grammar (tokens.Grammar), so every prediction parses;
greedy decoding gives one answer, beam search ranked alternatives.
"""

import hashlib
import json
import os
from dataclasses import dataclass, field

from freecad_img2cad import program
from freecad_img2cad.structure import Structure

from ..weightfiles import (WeightsError, check_feature_encoder, read_metadata, read_tensors,
                           vocabulary_difference, weights_id)
from . import inputs, tokens

WEIGHTS_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "weights")
DEFAULT_WEIGHTS = os.path.join(WEIGHTS_DIR, "structure-builtin.safetensors")
FORMAT = "img2cad-structure-model"


@dataclass
class StructurePrediction:
    structure: Structure  # category and symmetry set
    score: float  # log-probability (or similar): higher is better
    source: str  # "builtin", "ollama:<model>", "vlm:<folder>"
    notes: list = field(default_factory=list)  # repairs applied, in order


class StructurePredictor:
    """Base of every backend."""

    source = "unknown"

    def predict(self, image, category="auto", n=1):
        """image: H x W x 3 uint8 RGB array; category: a category or "auto"; n ranked alternatives."""
        raise NotImplementedError


def check_request(category, n):
    """The category as a Grammar wants it (None for auto); a clear error for bad arguments."""
    if category != "auto" and category not in program.CATEGORIES:
        raise ValueError("unknown category %r (expected auto or one of: %s)" % (category, ", ".join(program.CATEGORIES)))
    if not isinstance(n, int) or n < 1:
        raise ValueError("n must be a positive integer, got %r" % (n,))
    return None if category == "auto" else category


# ----------------------------------------------------------------------------- weights


def config_hash(config):
    """Hash of everything that must match between weights and code (not the training record)."""
    core = {k: config[k] for k in ("format", "model", "tokens", "limits")}
    return hashlib.sha256(json.dumps(core, sort_keys=True).encode("utf-8")).hexdigest()[:16]


def model_config(model_cfg, vocab, limits):
    from dataclasses import asdict

    config = {"format": FORMAT, "model": model_cfg.to_dict(), "tokens": list(vocab.tokens), "limits": asdict(limits)}
    config["config_hash"] = config_hash(config)
    return config


def save_weights(model, config, path):
    """`path` (.safetensors, float16) and its JSON config next to it, both written atomically."""
    from safetensors.torch import save_file

    from freecad_img2cad import files

    tensors = {k: (v.half() if v.is_floating_point() else v).contiguous() for k, v in model.state_dict().items()}
    with files.atomic_path(path) as tmp:
        save_file(tensors, tmp)
    files.write_text(config_path(path), json.dumps(config, indent=1) + "\n")


def config_path(weights):
    return weights[:-len(".safetensors")] + ".json" if weights.endswith(".safetensors") else weights + ".json"


def load_model(path):
    """(model in eval mode, config, Vocabulary, Limits) from shipped or trained weights."""
    from .model import ModelConfig, StructureModel

    cfg_file = config_path(path)
    config = read_metadata(cfg_file, path, FORMAT,
                           "missing (train with `img2cad train structure`, or pass the weights' path)")
    vocab = tokens.Vocabulary()
    difference = vocabulary_difference(config.get("tokens"), vocab.tokens, "token")
    if difference:
        raise WeightsError(cfg_file, "the tokens the weights were trained with differ from this code's "
                           "(stage1.tokens, labels from freecad_img2cad.program.VOCABULARY): %s; retrain the model"
                           % difference)
    try:
        model_cfg = ModelConfig(**config["model"])
        limits = tokens.Limits(**config["limits"])
    except (KeyError, TypeError, ValueError) as e:
        raise WeightsError(cfg_file, "bad model or limits section (%s)" % e) from None
    if config.get("config_hash") != config_hash(config):
        raise WeightsError(cfg_file, "config_hash %r does not match its contents" % config.get("config_hash"))
    if model_cfg.encoder == "efficientnet-lite0":
        from ..features.efficientnet import WEIGHTS_ID

        check_feature_encoder(cfg_file, config.get("training", {}).get("feature_weights_id"), WEIGHTS_ID,
                              "img2cad train structure --encoder efficientnet-lite0")
    model = StructureModel(model_cfg)
    state, _ = read_tensors(path)
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = [k for k in expected if k in state and tuple(state[k].shape) != tuple(expected[k].shape)]
    if missing or unexpected or wrong:
        raise WeightsError(path, "tensors do not match %s: missing %s, unexpected %s, wrong shape %s"
                           % (os.path.basename(cfg_file), missing[:3], unexpected[:3], wrong[:3]))
    model.load_state_dict({k: v.to(expected[k].dtype) for k, v in state.items()})
    model.eval()
    return model, config, vocab, limits


# ----------------------------------------------------------------------------- decoding


def greedy(model, vocab, images, categories, limits):
    """Batched grammar-constrained greedy decoding: per image (token ids, log-probability)."""
    import torch

    from .model import select_rows

    with torch.no_grad():
        memory = model.memory(images)
        caches = [[] for _ in model.layers]
        grammars = [tokens.Grammar(vocab, c, limits) for c in categories]
        bos = vocab.id(tokens.BOS)
        seqs = [[bos] for _ in grammars]
        scores = [0.0] * len(grammars)
        for g in grammars:
            g.step(bos)
        active = list(range(len(grammars)))
        last = torch.full((len(active),), bos, dtype=torch.long)
        position = 0
        while active:
            logp = model.step(last, position, memory, caches)
            mask = torch.full_like(logp, float("-inf"))
            for row, i in enumerate(active):
                mask[row, grammars[i].allowed()] = 0.0
            best = (logp + mask).max(dim=-1)
            keep = []
            for row, i in enumerate(active):
                t = int(best.indices[row])
                grammars[i].step(t)
                seqs[i].append(t)
                scores[i] += float(best.values[row])
                if not grammars[i].done:
                    keep.append(row)
            if len(keep) < len(active):
                memory = select_rows(memory, caches, torch.tensor(keep, dtype=torch.long))
            active = [active[row] for row in keep]
            last = best.indices[keep]
            position += 1
    return list(zip(seqs, scores))


def beam(model, vocab, image, category, limits, width, n):
    """Grammar-constrained beam search on one image: the best `n` (token ids, log-probability)."""
    import torch

    from .model import select_rows

    with torch.no_grad():
        memory = model.memory(image)
        caches = [[] for _ in model.layers]
        bos = vocab.id(tokens.BOS)
        start = tokens.Grammar(vocab, category, limits)
        start.step(bos)
        beams = [(start, [bos], 0.0)]
        finished = []
        position = 0
        while beams and len(finished) < width:
            last = torch.tensor([ids[-1] for _, ids, _ in beams], dtype=torch.long)
            logp = model.step(last, position, memory, caches)
            candidates = []
            for row, (g, ids, score) in enumerate(beams):
                allowed = g.allowed()
                values = logp[row, allowed]
                for j in torch.topk(values, min(width, len(allowed))).indices.tolist():
                    candidates.append((score + float(values[j]), row, allowed[j]))
            candidates.sort(key=lambda c: -c[0])
            survivors, rows = [], []
            for score, row, t in candidates[:width]:
                g = beams[row][0].copy()
                g.step(t)
                ids = beams[row][1] + [t]
                if g.done:
                    finished.append((ids, score))
                else:
                    survivors.append((g, ids, score))
                    rows.append(row)
            if rows:
                memory = select_rows(memory, caches, torch.tensor(rows, dtype=torch.long))
            beams = survivors
            position += 1
    finished.sort(key=lambda f: -f[1])
    return finished[:n]


class BuiltinPredictor(StructurePredictor):
    """The shipped CNN + transformer model with grammar-constrained decoding."""

    source = "builtin"

    def __init__(self, path=None, beam_width=4, threads=None):
        import torch

        self.path = path or DEFAULT_WEIGHTS
        self.model, self.config, self.vocab, self.limits = load_model(self.path)
        self.inputs = inputs.for_config(self.model.cfg)
        self.id = weights_id(os.path.splitext(os.path.basename(self.path))[0], self.config["config_hash"], self.path)
        self.beam_width = beam_width
        if threads:
            torch.set_num_threads(threads)

    def tensor(self, images):
        """The model's input for photos: pixels (cnn) or the frozen encoder's maps (efficientnet-lite0)."""
        return self.inputs.of_photos(images)

    def predict(self, image, category="auto", n=1):
        wanted = check_request(category, n)
        x = self.tensor([image])
        if n == 1:
            found = greedy(self.model, self.vocab, x, [wanted], self.limits)
        else:
            found = beam(self.model, self.vocab, x, wanted, self.limits, max(self.beam_width, n), n)
        return [StructurePrediction(self.vocab.decode(ids, wanted), score, self.source, []) for ids, score in found]

    def predict_batch(self, images, categories):
        """Greedy predictions for many images at once (evaluation); categories: per image, or "auto"."""
        wanted = [check_request(c, 1) for c in categories]
        found = greedy(self.model, self.vocab, self.tensor(images), wanted, self.limits)
        return [StructurePrediction(self.vocab.decode(ids, c), score, self.source, [])
                for (ids, score), c in zip(found, wanted)]


def load_predictor(kind="builtin", path=None, **options):
    """A StructurePredictor: "builtin" (path: weights, default the shipped ones), "ollama"
    (options: model, url, timeout), "vlm" (path: a local transformers model folder)."""
    if kind == "builtin":
        return BuiltinPredictor(path, **options)
    if kind == "ollama":
        from . import ollama

        return ollama.OllamaPredictor(**options)
    if kind == "vlm":
        from . import vlm

        return vlm.VLMPredictor(path, **options)
    raise ValueError("unknown predictor kind %r (expected builtin, ollama or vlm)" % (kind,))
