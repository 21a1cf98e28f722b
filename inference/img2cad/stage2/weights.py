"""Assembler weight files: `<stem>.safetensors` (tensors) + `<stem>.json` (model config, per-category
standardisation tables, flow shift, how they were trained, a git-independent config hash).

A missing file, a file of another model, weights trained with another label vocabulary or on
another frozen encoder's features, or a config that does not fit the tensors is a `WeightsError`
naming the file and the mismatch, never a half-loaded model. Weights are per category:
`stem_in_folder` finds a category's in a folder of them (what `--assembler-model DIR` gives).
"""

import hashlib
import json
import os

from freecad_img2cad import files, program

from ..weightfiles import (WeightsError, check_feature_encoder, read_metadata, read_tensors,
                           vocabulary_difference, weights_id)
from . import encoding
from .model import ModelConfig, TrAssembler

FORMAT = "img2cad-assembler"
VERSION = 1
WEIGHTS_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "weights")


def config_hash(model, standardiser, shift):
    """Hash of the metadata as written (dicts), so files that predate a config field stay valid."""
    text = json.dumps({"model": model, "standardiser": standardiser, "shift": shift}, sort_keys=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def default_stem(category):
    return os.path.join(WEIGHTS_DIR, "assembler-%s" % category)


def stem_in_folder(folder, category):
    """The stem of `category`'s weights in a folder of per-category weights (assembler-<category>
    .json and .safetensors, as `img2cad train assembler` names them), or a WeightsError saying
    which are there."""
    stem = os.path.join(folder, "assembler-%s" % category)
    if os.path.isfile(stem + ".json") and os.path.isfile(stem + ".safetensors"):
        return stem
    present = sorted(c for c in program.CATEGORIES if os.path.isfile(os.path.join(folder, "assembler-%s.json" % c)))
    raise WeightsError(stem + ".json", "the folder has no %s weights (assembler-%s.json and .safetensors); "
                       "it has weights for: %s" % (category, category, ", ".join(present) or "no category"))


def save(stem, model, standardiser, shift, extra):
    """Write both files atomically; returns the weights id (`weightfiles.weights_id`)."""
    from safetensors.torch import save_file

    config, table = model.config.to_dict(), standardiser.to_dict()
    digest = config_hash(config, table, shift)
    meta = {"format": FORMAT, "version": VERSION, "model": config, "standardiser": table, "shift": shift,
            "config_hash": digest, **extra}
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.weights().items()}
    with files.atomic_path(stem + ".safetensors") as tmp:
        save_file(tensors, tmp, metadata={"config_hash": digest})
    files.write_text(stem + ".json", json.dumps(meta, indent=1) + "\n")
    return weights_id(os.path.basename(stem), digest, stem + ".safetensors")


def load(stem, category=None, encoder_id=None):
    """(model in eval mode, standardiser, shift, metadata) from `stem` (.json/.safetensors optional).
    Weights on the frozen encoder's features must have been trained on the features of
    `encoder_id`'s weights (default: this code's encoder, features.efficientnet.WEIGHTS_ID)."""
    for suffix in (".json", ".safetensors"):
        if stem.endswith(suffix):
            stem = stem[:-len(suffix)]
    meta_path, tensor_path = stem + ".json", stem + ".safetensors"
    meta = read_metadata(meta_path, tensor_path, FORMAT,
                         "assembler weights not found (train them with `img2cad train assembler`)")
    if meta.get("version") != VERSION:
        raise WeightsError(meta_path, "%s version %r, this code reads version %d" % (FORMAT, meta.get("version"), VERSION))
    try:
        config = ModelConfig.from_dict(meta["model"])
        standardiser = encoding.Standardiser.from_dict(meta["standardiser"])
        shift = float(meta["shift"])
    except (KeyError, TypeError, ValueError) as e:
        raise WeightsError(meta_path, "malformed metadata (%s)" % e) from None
    if category is not None and config.category != category:
        raise WeightsError(meta_path, "weights are for category %s, not %s (to serve every category, give a folder "
                           "of per-category weights, assembler-<category>.json)" % (config.category, category))
    _check_vocabulary(config, meta_path)
    _check_image_encoder(config, meta_path, encoder_id)
    digest = config_hash(meta["model"], meta["standardiser"], meta["shift"])
    if digest != meta.get("config_hash"):
        raise WeightsError(meta_path, "config hash %s does not match its contents (%s)" % (meta.get("config_hash"), digest))
    state, header = read_tensors(tensor_path)
    tensor_hash = header.get("config_hash")
    if tensor_hash != digest:
        raise WeightsError(tensor_path, "tensors belong to config %s, the metadata is config %s" % (tensor_hash, digest))
    model = TrAssembler(config)
    try:
        model.load_weights(state)
    except ValueError as e:
        raise WeightsError(tensor_path, str(e)) from None
    model.eval()
    meta["id"] = weights_id(os.path.basename(stem), digest, tensor_path)
    return model, standardiser, shift, meta


def _check_image_encoder(config, meta_path, encoder_id):
    if config.image_encoder != "efficientnet-lite0":
        return
    from ..features.efficientnet import WEIGHTS_ID

    check_feature_encoder(meta_path, config.image_encoder_id, encoder_id or WEIGHTS_ID,
                          "img2cad train assembler --image-encoder efficientnet-lite0")


def _check_vocabulary(config, meta_path):
    """The part labels the weights were trained with must be the code's, in the same order: the
    model knows a label only by its index."""
    expected = program.VOCABULARY.get(config.category)
    if expected is None:
        raise WeightsError(meta_path, "unknown category %r (expected one of: %s)"
                           % (config.category, ", ".join(program.CATEGORIES)))
    difference = vocabulary_difference(config.vocabulary, expected)
    if difference:
        raise WeightsError(meta_path, "the %s labels the weights were trained with differ from "
                           "freecad_img2cad.program.VOCABULARY: %s; retrain them, or restore the vocabulary"
                           % (config.category, difference))
