"""The work behind `build` and `predict`: photo -> pre-processing -> stage 1 (structures) ->
stage 2 (programs) -> known-dimension scale -> CAD build in the kernel child -> candidates
with their program, mesh (STL), STEP, thumbnail and the model drawn over the photo.

The models are loaded once, on first use or at start-up (`warm_up`), and kept. Binary
outputs travel as base64 strings, the STEP file as text.
"""

import base64
import binascii
import functools
import threading
import time

from freecad_img2cad import program

from . import dimensions, images, preprocess
from .protocol import BAD_INPUT, INVALID_PARAMS, RpcError, param

CATEGORIES = ("auto",) + program.CATEGORIES
BUILD_FORMATS = ("stl", "step", "thumbnail")
PREDICT_FORMATS = BUILD_FORMATS + ("overlay",)
MAX_CANDIDATES = 8
BINARY = ("stl", "thumbnail", "overlay")


class Models:
    """The model stages, loaded on first use and kept warm: one structure predictor and one
    assembler per category (stage 2's weights are per category).

    `load_predictor()` and `load_assembler(category)` build them (defaults: the shipped weights
    of img2cad.stage1 / img2cad.stage2); a failure is remembered and reported by `health`."""

    def __init__(self, load_predictor=None, load_assembler=None):
        self._load_predictor = load_predictor or predictor_loader(None)
        self._load_assembler = load_assembler or assembler_loader(None)
        self._loaded, self._errors, self._seconds = {}, {}, {}
        self._lock = threading.Lock()

    def predictor(self):
        return self._get("structure", self._load_predictor)

    def assembler(self, category):
        return self._get("assembler:%s" % category, lambda: self._load_assembler(category))

    def _get(self, key, load):
        with self._lock:
            if key not in self._loaded:
                started = time.monotonic()
                try:
                    self._loaded[key] = load()
                except Exception as e:  # missing package, weights or a mismatch: the message says which
                    self._errors[key] = "%s: %s" % (type(e).__name__, e)
                    raise RpcError(BAD_INPUT, "the %s model is not available (%s)" % (key, self._errors[key])) from None
                self._errors.pop(key, None)
                self._seconds[key] = round(time.monotonic() - started, 3)
            return self._loaded[key]

    def describe(self):
        keys = ["structure"] + ["assembler:%s" % c for c in program.CATEGORIES]
        return {key: ({"loaded": True, "load_seconds": self._seconds[key]} if key in self._loaded
                      else {"loaded": False, "error": self._errors.get(key)}) for key in keys}


def predictor_loader(path):
    """load() -> the stage-1 predictor of the weights at `path` (None: the shipped ones)."""
    def load():
        from ..stage1.predictor import load_predictor

        return load_predictor(path=path)
    return load


def assembler_loader(path):
    """load(category) -> the stage-2 assembler of the weights stem `path` (None: the shipped
    weights of that category)."""
    def load(category):
        from ..stage2.assembler import load_assembler

        return load_assembler(path=path, category=category)
    return load


class Pipeline:
    def __init__(self, models, kernel):
        self.models, self.kernel = models, kernel

    def methods(self):
        return {"build": self.build, "predict": self.predict}

    def warm_up(self):
        """Start the kernel child and load every model now instead of on the first request."""
        self.kernel.start()
        loads = [self.models.predictor] + [functools.partial(self.models.assembler, c) for c in program.CATEGORIES]
        for load in loads:
            try:
                load()
            except RpcError:
                pass  # health reports it; predict will say it again

    # ---------------------------------------------------------------- build

    def build(self, params, job):
        data = param(params, "program", dict)
        try:
            prog = program.from_dict(data)
        except program.ProgramError as e:
            raise RpcError(BAD_INPUT, "params.program: %s" % e) from None
        formats = _formats(params, BUILD_FORMATS, ["stl", "step"])
        stem = param(params, "stem", str, default="model")
        job.progress("build", 0.1, "building %d parts" % len(prog.parts))
        outputs = self._build(prog, formats, stem, job)
        job.progress("build", 1.0, "built")
        return outputs

    def _build(self, prog, formats, stem, job, photo=None):
        request = {"program": program.to_dict(prog), "formats": formats, "stem": stem}
        if photo is not None:
            request["photo"], request["mask"] = photo.image, photo.mask
        return _encoded(self.kernel.build(request, job.deadline, job.check))

    # ---------------------------------------------------------------- predict

    def predict(self, params, job):
        options = predict_options(params)
        timings = {}
        started = time.monotonic()
        job.progress("decode", 0.02, "reading %s" % options["name"])
        try:
            rgb, alpha = images.load(options["source"], options["name"])
        except images.ImageError as e:
            raise RpcError(BAD_INPUT, str(e)) from None
        prepared = preprocess.prepare(rgb, alpha)
        timings["preprocess"] = _since(started)
        job.progress("preprocess", 0.08, "object found" if prepared.found else "no object stood out: using the whole photo")

        n = options["candidates"]
        mark = time.monotonic()
        structures = self.models.predictor().predict(prepared.image, category=options["category"], n=n)
        job.check()  # cancelled or out of time while the model ran
        if not structures:
            raise RpcError(BAD_INPUT, "%s: the structure model proposed nothing" % options["name"])
        timings["structure"] = _since(mark)
        job.progress("structure", 0.3, "%d structure(s)" % len(structures))

        mark = time.monotonic()
        drafts, rejected = [], []
        shares = _shares(n, len(structures))
        for number, (chosen, count) in enumerate(zip(structures, shares)):
            category = chosen.structure.category or options["category"]
            assembler = self.models.assembler(category)
            programs = assembler.sample(prepared.image, chosen.structure, n=count, steps=options["steps"],
                                        guidance=options["guidance"], seed=options["seed"] + number)
            drafts.extend((chosen, prog) for prog in programs)
            rejected.extend({"structure": number, "error": e} for e in getattr(assembler, "last_report", {}).get("dropped", ()))
            job.progress("assemble", 0.3 + 0.4 * (number + 1) / len(shares),
                         "%d program(s) for structure %d of %d" % (len(programs), number + 1, len(shares)))
        timings["assemble"] = _since(mark)

        mark = time.monotonic()
        candidates = []
        for index, (chosen, prog) in enumerate(drafts):
            try:
                prog, factor = self._scaled(prog, options["known_dimension"])
                outputs = self._build(prog, options["formats"], options["stem"], job,
                                      prepared if "overlay" in options["formats"] else None)
            except RpcError as e:
                if e.code != BAD_INPUT:
                    raise  # cancelled or out of time: the whole request stops
                rejected.append({"index": index, "error": e.message})
                continue
            finally:
                job.progress("build", 0.7 + 0.3 * (index + 1) / len(drafts),
                             "built candidate %d of %d" % (index + 1, len(drafts)))
            candidates.append(dict(outputs, index=index, program=program.to_dict(prog), score=chosen.score,
                                   source=chosen.source, scale=factor))
        timings["build"] = _since(mark)
        if not candidates:
            raise RpcError(BAD_INPUT, "%s: no candidate could be built (%s)" % (
                options["name"], "; ".join(r["error"] for r in rejected)))
        candidates.sort(key=lambda c: -c["score"])
        timings["total"] = _since(started)
        return {"image": options["name"], "candidates": candidates, "rejected": rejected, "seconds": timings,
                "object_found": prepared.found, "crop_box": list(prepared.box)}

    def _scaled(self, prog, known):
        if known is None:
            return prog, 1.0
        try:
            return dimensions.apply(prog, known)
        except (dimensions.DimensionError, program.ProgramError) as e:
            raise RpcError(BAD_INPUT, str(e)) from None


def _shares(n, available):
    """How many programs to sample from each of the ranked structures: one each from the
    best n, the rest (when fewer came back) from the best."""
    shares = [1] * min(n, available)
    shares[0] += n - len(shares)
    return shares


def predict_options(params):
    """The checked parameters of `predict`; RpcError(INVALID_PARAMS) names the bad one."""
    path = param(params, "image", str, default="")
    encoded = param(params, "image_base64", str, default="")
    if bool(path) == bool(encoded):
        raise RpcError(INVALID_PARAMS, "give exactly one of params.image (a path) and params.image_base64")
    if encoded:
        try:
            source = base64.b64decode(encoded, validate=True)
        except (binascii.Error, ValueError):
            raise RpcError(INVALID_PARAMS, "params.image_base64 is not base64") from None
    else:
        source = path
    name = param(params, "name", str, default=path or "image")
    known = param(params, "known_dimension", str, default="")
    try:
        known = dimensions.parse(known) if known else None
    except dimensions.DimensionError as e:
        raise RpcError(INVALID_PARAMS, "params.known_dimension: %s" % e) from None
    return {
        "source": source, "name": name, "stem": program.stem(name),
        "category": param(params, "category", str, default="auto", choices=CATEGORIES),
        "candidates": param(params, "candidates", int, default=1, low=1, high=MAX_CANDIDATES),
        "steps": param(params, "steps", int, default=32, low=1, high=1000),
        "guidance": param(params, "guidance", bool, default=True),
        "seed": param(params, "seed", int, default=0, low=0, high=2 ** 31 - 1),
        "known_dimension": known,
        "formats": _formats(params, PREDICT_FORMATS, ["stl", "step", "thumbnail"]),
    }


def _formats(params, allowed, default):
    formats = param(params, "formats", list, default=default)
    unknown = [f for f in formats if f not in allowed]
    if unknown:
        raise RpcError(INVALID_PARAMS, "params.formats: unknown format %r (choose from %s)" % (unknown[0], ", ".join(allowed)))
    return list(dict.fromkeys(formats))


def _encoded(outputs):
    return {k: base64.b64encode(v).decode("ascii") if k in BINARY else v for k, v in outputs.items()}


def _since(mark):
    return round(time.monotonic() - mark, 4)
