"""Reading shipped or trained weight files: a JSON metadata file beside a safetensors file.

Both model stages keep their weights this way; the checks every loader needs (both files
present, readable JSON of the right format, readable tensors) live here once, so a bad file
gives the same kind of error — a `WeightsError` naming the file and the cause — whichever
model it belongs to.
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


def weights_id(name, config_hash, tensor_path):
    """`name@digest`, the digest covering the config hash and the tensor file's bytes: retrained
    weights of an unchanged config get a new id, so reports and programs can tell them apart."""
    digest = hashlib.sha256(config_hash.encode("utf-8"))
    with open(tensor_path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return "%s@%s" % (name, digest.hexdigest()[:16])
