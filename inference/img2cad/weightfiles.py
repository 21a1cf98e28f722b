"""Reading shipped or trained weight files: a JSON metadata file beside a safetensors file.

Both model stages keep their weights this way; the checks every loader needs (both files
present, readable JSON of the right format, readable tensors, the vocabulary the weights were
trained with) live here once, so a bad file gives the same kind of error — a `WeightsError`
naming the file and the cause — whichever model it belongs to.
"""

import hashlib
import json
import os


class WeightsError(ValueError):
    """Model weights are missing or do not fit this code: `path` says which file, `reason` why."""

    def __init__(self, path, reason):
        self.path, self.reason = path, reason
        super().__init__("%s: %s" % (path, reason))


def read_metadata(meta_path, tensor_path, fmt, missing_hint):
    """The metadata dict of a pair of weight files, after checking both exist and the format."""
    for path in (tensor_path, meta_path):
        if not os.path.isfile(path):
            raise WeightsError(path, missing_hint)
    try:
        with open(meta_path, encoding="utf-8") as f:
            meta = json.load(f)
    except (OSError, ValueError) as e:
        raise WeightsError(meta_path, "unreadable (%s)" % e) from None
    if not isinstance(meta, dict) or meta.get("format") != fmt:
        raise WeightsError(meta_path, "not %s weights metadata (format %r)"
                           % (fmt, meta.get("format") if isinstance(meta, dict) else None))
    return meta


def read_tensors(tensor_path):
    """(state dict, the file's own metadata) of a safetensors file."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file, safe_open

    try:
        with safe_open(tensor_path, "pt") as f:
            header = f.metadata() or {}
        return load_file(tensor_path), header
    except (SafetensorError, OSError, ValueError) as e:
        raise WeightsError(tensor_path, "unreadable safetensors file (%s)" % e) from None


def vocabulary_difference(stored, expected, noun="label"):
    """None when the weights' vocabulary is the code's, entry for entry; else what differs, for an
    error message. Weights index their vocabulary by position, so a swap matters: weights trained
    with `seat` and `leg` swapped would read every seat as a leg."""
    stored, expected = list(stored or ()), list(expected)
    if stored == expected:
        return None
    if not stored:
        return "the file records no %s vocabulary" % noun
    moved = ["%s %d is %r in the file, %r here" % (noun, i, a, b)
             for i, (a, b) in enumerate(zip(stored, expected)) if a != b]
    only_file = [x for x in stored if x not in expected]
    only_code = [x for x in expected if x not in stored]
    parts = moved[:3] + (["%d more" % (len(moved) - 3)] if len(moved) > 3 else [])
    if only_file:
        parts.append("only in the file: %s" % ", ".join(map(repr, only_file[:5])))
    if only_code:
        parts.append("only here: %s" % ", ".join(map(repr, only_code[:5])))
    if len(stored) != len(expected):
        parts.append("%d %ss in the file, %d here" % (len(stored), noun, len(expected)))
    return "; ".join(parts)


def weights_id(name, config_hash, tensor_path):
    """`name@digest`, the digest covering the config hash and the tensor file's bytes: retrained
    weights of an unchanged config get a new id, so reports and programs can tell them apart."""
    digest = hashlib.sha256(config_hash.encode("utf-8"))
    with open(tensor_path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return "%s@%s" % (name, digest.hexdigest()[:16])


def check_feature_encoder(meta_path, recorded, expected, retrain):
    """Weights on a frozen encoder's features read its maps channel by channel: the maps of other
    encoder weights would be noise to them. `retrain`: the command that makes matching weights."""
    if recorded != expected:
        raise WeightsError(meta_path, "trained on the features of encoder %s, not of %s; retrain them with `%s` on a "
                           "feature cache of %s" % (recorded or "(none recorded)", expected, retrain, expected))
