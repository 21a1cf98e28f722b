"""The RPC side of `build` and `predict`: photo -> pre-processing -> img2cad.pipeline (the
candidates of every source, fitted to the photo and ranked) -> known-dimension scale -> CAD
build in the kernel child -> candidates with their program, mesh (STL), STEP, thumbnail and
the model drawn over the photo.

Each candidate is built exactly once, in the guarded kernel child, in rank order; `keep`
stops building once that many are built (a client that writes only the best one asks for 1
and pays for one build). A draw of which not one candidate builds is drawn again with new
seeds (RESAMPLES). Stage 2 and the fit check for a cancel or the time limit as they go.

The models are loaded once, on first use or at start-up (`warm_up`), and kept. Binary
outputs travel as base64 strings, the STEP file as text.
"""

import base64
import binascii
import collections
import functools
import time

from freecad_img2cad import program

from .. import pipeline as core
from ..stage2 import TEMPERATURE
from . import dimensions, images, preprocess
from .protocol import BAD_INPUT, INVALID_PARAMS, RpcError, param

CATEGORIES = ("auto",) + program.CATEGORIES
BUILD_FORMATS = ("stl", "step", "thumbnail")
PREDICT_FORMATS = BUILD_FORMATS + ("overlay",)
MAX_CANDIDATES = 8
MAX_RETRIEVED = 32
# When not one sample of a request builds (about 1 request in 15 with one sample on the val
# chairs), stage 2 draws again with new seeds, at most this many times, before giving up.
RESAMPLES = 2
RESAMPLE_SEED_STRIDE = 1000  # seeds of draw k: seed + structure number + k * stride
BINARY = ("stl", "thumbnail", "overlay")


class Models(core.Models):
    """The models of the server, loaded on first use and kept warm: one structure predictor,
    one assembler per category and, when given, the image encoder and the retrieval libraries
    (without them the candidates come from stages 1 and 2 alone). A load that failed is
    remembered and reported by `health`."""

    def __init__(self, load_predictor=None, load_assembler=None, load_encoder=None, load_library=None):
        super().__init__(load_predictor or predictor_loader(None), load_assembler or assembler_loader(None),
                         load_encoder or _no_library, load_library or _no_library)

    def describe(self):
        keys = ["structure", "encoder"] + ["%s:%s" % (role, c) for role in ("assembler", "library")
                                          for c in program.CATEGORIES]
        return {key: ({"loaded": True, "load_seconds": self.seconds[key]} if self.loaded(key)
                      else {"loaded": False, "error": self.errors.get(key)}) for key in keys}


def _no_library(*args):
    raise RuntimeError("this server was started without the retrieval library")


def predictor_loader(path):
    """load() -> the stage-1 predictor of the weights at `path` (None: the shipped ones)."""
    def load():
        from ..stage1.predictor import load_predictor

        return load_predictor(path=path)
    return load


def assembler_loader(path):
    """load(category) -> the stage-2 assembler of `path`: None (the shipped weights of that
    category), a folder of per-category weights (its assembler-<category> ones) or one weights
    file (its own category only: another one is a clear error naming the file)."""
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
        loads = [self.models.predictor, self.models.encoder] + [
            functools.partial(load, c) for c in program.CATEGORIES for load in (self.models.assembler, self.models.library)]
        for load in loads:
            try:
                load()
            except core.ModelUnavailable:
                pass  # health reports it; predict will say it again (or go on without the library)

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
        outputs = _encoded(self.kernel.build(_build_request(prog, formats, stem), job.deadline, job.check))
        job.progress("build", 1.0, "built")
        return outputs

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

        rejected = []
        for attempt in range(1 + RESAMPLES):  # a new draw when not one candidate built
            ranked, report = self._rank(prepared, options, job, attempt)
            rejected.extend({"attempt": attempt, "error": e} for e in report["dropped"])
            for stage, seconds in report["seconds"].items():
                timings[stage] = round(timings.get(stage, 0.0) + seconds, 4)
            mark = time.monotonic()
            candidates = self._build(ranked, prepared, options, job, attempt, rejected)
            timings["build"] = round(timings.get("build", 0.0) + time.monotonic() - mark, 4)
            if candidates:
                break
        if not candidates:
            raise RpcError(BAD_INPUT, "%s: no candidate could be built (%s)" % (
                options["name"], "; ".join(r["error"] for r in rejected) or "no source gave one"))
        timings["total"] = _since(started)
        return {"image": options["name"], "candidates": candidates, "rejected": rejected, "seconds": timings,
                "object_found": prepared.found, "crop_box": list(prepared.box), "notes": report["notes"]}

    def _rank(self, prepared, options, job, attempt):
        settings = core.Options(
            category=options["category"], structures=options["candidates"], retrieved=options["retrieved"],
            steps=options["steps"], guidance=options["guidance"], temperature=options["temperature"],
            seed=options["seed"] + RESAMPLE_SEED_STRIDE * attempt, fit=options["fit"],
            regularise=options["keep"])  # every candidate it may build

        def progress(stage, fraction, message, **extra):
            job.notify(dict({"stage": stage, "fraction": round(0.05 + 0.65 * fraction, 4), "message": message}, **extra))
            job.check()

        try:
            return core.predict(self.models, prepared.image, prepared.mask if prepared.found else None, settings,
                                progress, job.check)
        except core.ModelUnavailable as e:
            raise RpcError(BAD_INPUT, str(e)) from None
        except ValueError as e:
            raise RpcError(BAD_INPUT, "%s: %s" % (options["name"], e)) from None

    def _build(self, ranked, prepared, options, job, attempt, rejected):
        """The built candidates, best first: built in rank order in the kernel child until
        `keep` are built; one that fails to scale or build lets the next one in."""
        built, waiting = [], list(enumerate(ranked))
        building = collections.deque()
        try:
            while waiting or building:
                while waiting and len(built) + len(building) < options["keep"]:
                    index, candidate = waiting.pop(0)
                    try:
                        prog, factor = _scaled(candidate.program, options["known_dimension"])
                    except RpcError as e:
                        rejected.append({"index": index, "attempt": attempt, "error": e.message})
                        continue
                    self.kernel.submit(_build_request(prog, options["formats"], options["stem"], prepared))
                    building.append((index, candidate, prog, factor))
                if not building:
                    break
                index, candidate, prog, factor = building.popleft()
                try:
                    outputs = _encoded(self.kernel.collect(job.deadline, job.check))
                except RpcError as e:
                    if e.code != BAD_INPUT:
                        raise  # cancelled or out of time: the whole request stops
                    rejected.append({"index": index, "attempt": attempt, "error": e.message})
                    continue
                built.append(dict(outputs, index=index, program=program.to_dict(prog), score=candidate.score,
                                  source=candidate.source, scale=factor,
                                  fit=dict(prog.metadata.get("fit", {}))))
                wanted = min(options["keep"], len(ranked))
                job.progress("build", 0.7 + 0.3 * len(built) / wanted, "built candidate %d of %d" % (len(built), wanted))
        except BaseException:
            if self.kernel.pending:  # stopped while builds were queued: they must not answer the next request
                self.kernel.stop()
                self.kernel.start()
            raise
        return built


def _build_request(prog, formats, stem, prepared=None):
    """What the kernel child gets: the program, the files wanted and, for the overlay, the photo."""
    request = {"program": program.to_dict(prog), "formats": formats, "stem": stem}
    if "overlay" in formats:
        request["photo"], request["mask"] = prepared.image, prepared.mask
    return request


def _scaled(prog, known):
    if known is None:
        return prog, 1.0
    try:
        return dimensions.apply(prog, known)
    except (dimensions.DimensionError, program.ProgramError) as e:
        raise RpcError(BAD_INPUT, str(e)) from None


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
        "keep": param(params, "keep", int, default=MAX_CANDIDATES, low=1, high=MAX_CANDIDATES),
        "steps": param(params, "steps", int, default=32, low=1, high=1000),
        "guidance": param(params, "guidance", bool, default=True),
        "temperature": param(params, "temperature", (int, float), default=TEMPERATURE, low=0, high=2),
        "seed": param(params, "seed", int, default=0, low=0, high=2 ** 31 - 1),
        "fit": param(params, "fit", str, default="fast", choices=core.FIT_MODES),
        "retrieved": param(params, "retrieved", int, default=core.Options.retrieved, low=0, high=MAX_RETRIEVED),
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
