"""The work behind `build` and `predict`: photo -> pre-processing -> stage 1 (structures) ->
stage 2 (programs) -> known-dimension scale -> CAD build in the kernel child -> candidates
with their program, mesh (STL), STEP, thumbnail and the model drawn over the photo.

Each candidate is built exactly once, in the guarded kernel child, and its files come from
that build; the child builds one structure's candidates while stage 2 samples the next
structure's. `keep` stops building once that many candidates are built (a client that writes
only the best one asks for 1 and pays for one build). A draw of which not one sample builds
is drawn again with new seeds (RESAMPLES). Stage 2 checks for a cancel or the time limit
after every sampling step.

The models are loaded once, on first use or at start-up (`warm_up`), and kept. Binary
outputs travel as base64 strings, the STEP file as text.
"""

import base64
import binascii
import collections
import functools
import threading
import time

from freecad_img2cad import program

from ..stage2 import TEMPERATURE
from . import dimensions, images, preprocess
from .protocol import BAD_INPUT, INVALID_PARAMS, RpcError, param

CATEGORIES = ("auto",) + program.CATEGORIES
BUILD_FORMATS = ("stl", "step", "thumbnail")
PREDICT_FORMATS = BUILD_FORMATS + ("overlay",)
MAX_CANDIDATES = 8
# When not one sample of a request builds (about 1 request in 15 with one sample on the val
# chairs), stage 2 draws again with new seeds, at most this many times, before giving up.
RESAMPLES = 2
RESAMPLE_SEED_STRIDE = 1000  # seeds of draw k: seed + structure number + k * stride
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

        mark = time.monotonic()
        structures = self.models.predictor().predict(prepared.image, category=options["category"],
                                                     n=options["candidates"])
        job.check()  # cancelled or out of time while the model ran
        if not structures:
            raise RpcError(BAD_INPUT, "%s: the structure model proposed nothing" % options["name"])
        timings["structure"] = _since(mark)
        job.progress("structure", 0.3, "%d structure(s)" % len(structures))

        structures.sort(key=lambda s: -s.score)  # stable; the candidates come in this order
        candidates, rejected, spent = [], [], {"assemble": 0.0, "build": 0.0}
        for attempt in range(1 + RESAMPLES):  # a new draw when not one candidate built
            candidates = self._draw(prepared, structures, options, job, attempt, rejected, spent)
            if candidates:
                break
        timings.update((stage, round(seconds, 4)) for stage, seconds in spent.items())
        if not candidates:
            raise RpcError(BAD_INPUT, "%s: no candidate could be built (%s)" % (
                options["name"], "; ".join(r["error"] for r in rejected)))
        timings["total"] = _since(started)
        return {"image": options["name"], "candidates": candidates, "rejected": rejected, "seconds": timings,
                "object_found": prepared.found, "crop_box": list(prepared.box)}

    def _draw(self, prepared, structures, options, job, attempt, rejected, spent):
        """The built candidates of one draw: stage 2's samples of each ranked structure, most
        typical first, built in the kernel child while stage 2 samples the next structure.
        Samples that do not validate or build go to `rejected`; `spent` adds up the seconds
        of sampling ("assemble") and of waiting for builds after it ("build")."""
        builds = _Builds(self.kernel, options, prepared, job, attempt, rejected)
        shares = _shares(options["candidates"], len(structures))
        try:
            for number, (chosen, count) in enumerate(zip(structures, shares)):
                mark = time.monotonic()
                category = chosen.structure.category or options["category"]
                assembler = self.models.assembler(category)
                # build=False: each candidate is built once, in the guarded kernel child
                programs = assembler.sample(prepared.image, chosen.structure, n=count, steps=options["steps"],
                                            guidance=options["guidance"], temperature=options["temperature"],
                                            seed=options["seed"] + number + RESAMPLE_SEED_STRIDE * attempt,
                                            on_step=_sampling_progress(job, number, len(shares)), build=False)
                spent["assemble"] += time.monotonic() - mark
                rejected.extend({"structure": number, "attempt": attempt, "error": e}
                                for e in getattr(assembler, "last_report", {}).get("dropped", ()))
                job.progress("assemble", 0.3 + 0.4 * (number + 1) / len(shares),
                             "%d program(s) for structure %d of %d%s" % (
                                 len(programs), number + 1, len(shares), " (new draw %d)" % attempt if attempt else ""))
                builds.add(chosen, programs)
            mark = time.monotonic()
            candidates = builds.finish()
            spent["build"] += time.monotonic() - mark
            return candidates
        except BaseException:
            if self.kernel.pending:  # stopped while builds were queued: they must not answer the next request
                self.kernel.stop()
                self.kernel.start()
            raise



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


class _Builds:
    """The builds of one draw in the kernel child: drafts go in in order, at most `keep` are
    built or building at a time, and each one that fails lets the next draft in."""

    def __init__(self, kernel, options, prepared, job, attempt, rejected):
        self.kernel, self.options, self.prepared, self.job = kernel, options, prepared, job
        self.attempt, self.rejected = attempt, rejected
        self.waiting, self.building, self.built = collections.deque(), collections.deque(), []
        self.count = 0

    def add(self, chosen, programs):
        for prog in programs:
            self.waiting.append((self.count, chosen, prog))
            self.count += 1
        self._fill()

    def _fill(self):
        while self.waiting and len(self.built) + len(self.building) < self.options["keep"]:
            index, chosen, prog = self.waiting.popleft()
            try:
                prog, factor = _scaled(prog, self.options["known_dimension"])
            except RpcError as e:
                self._reject(index, e)
                continue
            self.kernel.submit(_build_request(prog, self.options["formats"], self.options["stem"], self.prepared))
            self.building.append((index, chosen, prog, factor))

    def finish(self):
        """The built candidates, in draft order."""
        while self.building:
            index, chosen, prog, factor = self.building.popleft()
            try:
                outputs = _encoded(self.kernel.collect(self.job.deadline, self.job.check))
            except RpcError as e:
                if e.code != BAD_INPUT:
                    raise  # cancelled or out of time: the whole request stops
                self._reject(index, e)
            else:
                self.built.append(dict(outputs, index=index, program=program.to_dict(prog), score=chosen.score,
                                       source=chosen.source, scale=factor))
                wanted = min(self.options["keep"], self.count)
                self.job.progress("build", 0.7 + 0.3 * len(self.built) / wanted,
                                  "built candidate %d of %d" % (len(self.built), wanted))
            self._fill()
        return self.built

    def _reject(self, index, error):
        self.rejected.append({"index": index, "attempt": self.attempt, "error": error.message})


def _sampling_progress(job, number, structures):
    """on_step for stage 2: a progress notification per sampling step (with "step" and
    "steps"), and the checkpoint where a cancel or the time limit stops the request mid-sampling."""
    def on_step(i, steps):
        job.notify({"stage": "assemble", "fraction": round(0.3 + 0.4 * (number + (i + 1) / steps) / structures, 4),
                    "message": "structure %d of %d: step %d of %d" % (number + 1, structures, i + 1, steps),
                    "step": i + 1, "steps": steps})
        job.check()
    return on_step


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
        "keep": param(params, "keep", int, default=MAX_CANDIDATES, low=1, high=MAX_CANDIDATES),
        "steps": param(params, "steps", int, default=32, low=1, high=1000),
        "guidance": param(params, "guidance", bool, default=True),
        "temperature": param(params, "temperature", (int, float), default=TEMPERATURE, low=0, high=2),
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
