"""From a prepared photo to ranked candidate programs: the one path that the server (and so
`predict`, `convert` and the FreeCAD batch) and `img2cad evaluate` all run.

Candidates come from every source, each recorded in its program's `metadata.candidate`:
- "structure": stage 2's sample for each of stage 1's top structures (the paper's pipeline);
- "library": the nearest training programs by frozen image embedding and, with a mask, by
  silhouette (library.py), as they are;
- "library-structure": stage 2's sample for the structures of the nearest few of those.
Stage 2's samples have their contacts repaired (fit.contacts); the library's programs are
the generator's own and touch already (repair changed none of 152 sampled). The prior order
is the nearest library program, stage 2's samples, then the other library programs. With
`fit` on, each is drawn against the photo's object mask from its best camera (the screen)
and ranked by mask IoU (`rank`); fit full also fits the best one's camera and
attributes (fit.fitting). `metadata.fit` records the IoU, the camera and what was done; with `fit` off,
or without a mask, the prior order stands and `metadata.fit.status` says why.

`Options.seed` seeds every random draw (stage 2's noise and guidance, the fit's CMA-ES), each
from a generator of its own: the same photo and options give the same programs in any process,
whatever ran before.
"""

import contextlib
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from freecad_img2cad import program, regularise, structure

from .fit import contacts, fitting, viewpoint
from .stage2 import TEMPERATURE

FIT_MODES = ("off", "fast", "full")  # fast: screen and rank; full: also fit the best candidate's attributes
FIT_GAIN = 0.02  # mask IoU an attribute fit must gain to be kept
REGULARISE_MARGIN = 0.01  # mask IoU regularising may lose before the unregularised program is kept
SOURCES = ("structure", "library", "library-structure")
REFINED = 4  # the best of the coarse screen whose camera search goes on to fitting.PATTERN_MIN_STEP


@dataclass
class Options:
    category: str = "auto"
    structures: int = 1  # stage-2 samples of stage 1's structures: one from each of the best, the rest from the best
    retrieved: int = 16  # nearest library programs
    restructured: int = 2  # of those, how many have their structure sampled by stage 2
    steps: int = 32
    guidance: bool = True
    temperature: float = TEMPERATURE
    seed: int = 0
    fit: str = "fast"
    fitted: int = 1  # candidates (best screened first) whose attributes mode full fits
    sources: tuple = SOURCES
    regularise: int = 1  # the best this many are regularised (freecad_img2cad.regularise; 0: none): those a
    # caller builds first. The rest come as fitted: at 0.05-0.5 s a program, all would cost more than the rest


@dataclass
class Candidate:
    program: object  # Program, metadata.candidate and metadata.fit filled in
    source: str
    score: float  # the ranking key: the fitted or screened IoU, else stage 1's order
    notes: list = field(default_factory=list)
    view: tuple = None  # where its camera search starts (the library bank's best view); None: near the first one's


class Models:
    """The models one process uses, each loaded once on first use and kept warm; a load that
    failed is remembered (the server's health reports it) and raises ModelUnavailable."""

    def __init__(self, load_predictor, load_assembler, load_encoder=None, load_library=None):
        self._loaders = {"structure": load_predictor, "assembler": load_assembler,
                         "encoder": load_encoder or default_encoder, "library": load_library or default_library}
        self._loaded, self.errors, self.seconds = {}, {}, {}
        self._lock = threading.RLock()

    def predictor(self):
        return self._get("structure", ())

    def assembler(self, category):
        return self._get("assembler", (category,))

    def encoder(self):
        return self._get("encoder", ())

    def library(self, category):
        return self._get("library", (category, self.encoder().id))

    def _get(self, role, args):
        key = ":".join((role,) + tuple(a for a in args[:1]))
        with self._lock:
            if key not in self._loaded:
                started = time.monotonic()
                try:
                    self._loaded[key] = self._loaders[role](*args)
                except Exception as e:  # missing package, weights or a mismatch: the message says which
                    self.errors[key] = "%s: %s" % (type(e).__name__, e)
                    raise ModelUnavailable(key, self.errors[key]) from None
                self.errors.pop(key, None)
                self.seconds[key] = round(time.monotonic() - started, 3)
            return self._loaded[key]

    def loaded(self, key):
        return key in self._loaded


class ModelUnavailable(RuntimeError):
    def __init__(self, key, reason):
        self.key, self.reason = key, reason
        super().__init__("the %s model is not available (%s)" % (key, reason))


def default_encoder():
    from .features.efficientnet import Encoder

    return Encoder()


def default_library(category, encoder_id):
    from . import library

    return library.load_checked(library.shipped_path(category), encoder_id)


def predict(models, image, mask, options, progress=None, check=None, given=None):
    """(ranked Candidates, report) for one prepared photo: `image` (H, W, 3) uint8 as the models
    see it, `mask` (H, W) bool the object in it (None: no fit). `progress(stage, fraction,
    message, **extra)` reports; `check()` raises to stop (cancel, time limit) and is called
    inside sampling and fitting. The report holds the seconds per stage, notes (a source that
    was not available) and the dropped samples. `given`: structures to use instead of stage
    1's (the benchmark's true-structure rows)."""
    progress = progress or (lambda *a, **k: None)
    check = check or (lambda: None)
    report = {"seconds": {}, "notes": [], "dropped": []}
    timer = _timer(report["seconds"])
    pool = []
    category = options.category
    if "structure" in options.sources and options.structures > 0:
        with timer("structure"):
            found = (models.predictor().predict(image, category=category, n=options.structures) if given is None
                     else [_Given(s) for s in given])
        check()
        found.sort(key=lambda s: -s.score)  # stable: the candidates come in this order
        if category == "auto" and found:
            category = found[0].structure.category or category
        for place, (prediction, count) in enumerate(zip(found, shares(options.structures, len(found)))):
            pool.append(("structure", prediction.structure, None, place, count))
        progress("structure", 0.15, "%d structure(s)" % len(found))
    if category == "auto":
        raise ValueError("the category is unknown: give one, or let stage 1 propose a structure")
    neighbours = []
    if {"library", "library-structure"} & set(options.sources) and options.retrieved > 0:
        with timer("retrieve"):
            try:
                vector = models.encoder().embed([image])[0]
                neighbours = models.library(category).nearest(vector, options.retrieved, mask)
            except ModelUnavailable as e:
                report["notes"].append(str(e))
        progress("retrieve", 0.2, "%d library program(s)" % len(neighbours))
    if "library-structure" in options.sources:
        for place, n in enumerate(neighbours[:options.restructured]):
            pool.append(("library-structure", structure.structure_of(n.program), n.id, place, 1))
    candidates = []
    with timer("assemble"):
        for number, (source, struct, ident, place, count) in enumerate(pool):
            on_step = _sampling_progress(progress, check, number, len(pool))
            for prog in _sample(models, image, struct, category, count, options, number, on_step, report):
                candidates.append(_candidate(prog, source, ident, place))
            progress("assemble", 0.2 + 0.3 * (number + 1) / len(pool),
                     "stage 2: %d of %d structure(s)" % (number + 1, len(pool)))
    if "library" in options.sources:  # the nearest program is the prior choice: it goes first
        retrieved = [_candidate(n.program, "library", n.id, place, n.view) for place, n in enumerate(neighbours)]
        candidates = retrieved[:1] + candidates + retrieved[1:]
    with timer("contacts"):
        candidates = [c if c.source == "library" else repaired(c) for c in candidates]
    if not candidates:
        return [], report
    with timer("fit"):
        ranked = rank(candidates, mask, options.fit, options.fitted, check, progress, options.seed)
    if options.regularise:
        with timer("regularise"):
            target = fitting.target(mask) if mask is not None and mask.any() and options.fit != "off" else None
            ranked = [regularised(c, target, check) if k < options.regularise else c for k, c in enumerate(ranked)]
    return ranked, report


def rank(candidates, mask, mode, fitted=1, check=None, progress=None, seed=0):
    """The candidates ordered by how well they fit `mask`: each is screened (drawn from its best
    camera and scored by mask IoU) and the best IoU goes first, exact ties in the prior order.
    The screen's camera search stops at a coarse step and only the best REFINED search on (on 78
    photo views of objects the library does not hold it picked as well as the full search, in 0.7
    of the time). The prior choice gets no bonus: on 750 photo views per category of such
    objects, the best IoU of the library's 16 nearest picked programs nearer the truth than the
    nearest by embedding and silhouette, with or without a margin for it
    (benchmarks/bench_selection.py, docs/benchmarks.md). Mode full then fits the best `fitted`
    (camera and attributes, fit.fitting, the k-th best with seed + k), kept when the IoU gains
    FIT_GAIN. Mode off, or no mask, keeps the order and says so in each program's metadata.fit."""
    progress = progress or (lambda *a, **k: None)
    if mode == "off" or mask is None or not mask.any():
        status = "off" if mode == "off" else "unfitted: the photo has no object mask"
        for c in candidates:
            _mark(c, {"status": status, "mode": mode})
        return candidates
    target = fitting.target(mask)
    view, screened = None, []
    for k, c in enumerate(candidates):
        starts = [np.asarray(c.view, float)] if c.view is not None else viewpoint.around(view)
        iou, found = fitting.screen(c.program, target, starts, check, coarse=True)
        view = view if view is not None else found
        _screened(c, mode, iou, found)
        screened.append((c, found))
        progress("fit", 0.5 + 0.3 * (k + 1) / len(candidates), "screened %d of %d" % (k + 1, len(candidates)))
    screened.sort(key=lambda pair: -pair[0].score)
    for c, found in screened[:REFINED]:
        _screened(c, mode, *fitting.refined(c.program, target, found, check))
    candidates.sort(key=lambda c: -c.score)
    if mode == "full":
        for k, c in enumerate(candidates[:fitted]):
            screened = c.program.metadata["fit"]
            done = fitting.fit(c.program, target, mode, [np.asarray(screened["camera"], float)], check, seed=seed + k)
            if done.iou >= screened["iou"] + FIT_GAIN:
                c.program = _with_metadata(done.program, c.program.metadata)
                c.score += done.iou - screened["iou"]
                _mark(c, {"status": "fitted", "mode": mode, "iou": round(done.iou, 4),
                          "start_iou": round(done.start_iou, 4), "camera": [round(v, 4) for v in done.view],
                          "evaluations": done.evaluations})
            progress("fit", 0.8 + 0.2 * (k + 1) / fitted, "fitted %d of %d" % (k + 1, fitted))
        candidates.sort(key=lambda c: -c.score)
    return candidates


@dataclass
class _Given:
    structure: object
    score: float = 0.0


def shares(n, available):
    """How many programs to sample from each of the ranked structures: one each from the
    best n, the rest (when fewer came back) from the best."""
    out = [1] * min(n, available)
    if out:
        out[0] += n - len(out)
    return out


def _sample(models, image, struct, category, count, options, number, on_step, report):
    """Stage 2's valid programs for one structure (build=False: the caller builds them, in
    the guarded kernel child); samples that do not validate go to report["dropped"]."""
    assembler = models.assembler(category)
    try:
        programs = assembler.sample(image, struct, n=count, steps=options.steps, guidance=options.guidance,
                                    temperature=options.temperature, seed=options.seed + number,
                                    on_step=on_step, build=False)
    except (program.ProgramError, ValueError) as e:
        report["dropped"].append("structure %d: %s" % (number, e))
        return []
    report["dropped"].extend(getattr(assembler, "last_report", {}).get("dropped", ()))
    return programs


def _sampling_progress(progress, check, number, structures):
    """on_step for stage 2: a progress report per sampling step, and the checkpoint where a
    cancel or the time limit stops the request mid-sampling."""
    def on_step(i, steps):
        progress("assemble", 0.2 + 0.3 * (number + (i + 1) / steps) / structures,
                 "structure %d of %d: step %d of %d" % (number + 1, structures, i + 1, steps), step=i + 1, steps=steps)
        check()
    return on_step


def _candidate(prog, source, ident, rank, view=None):
    meta = {"source": source, "rank": float(rank)}
    if ident:
        meta["id"] = ident
    return Candidate(_with_metadata(prog, dict(prog.metadata, candidate=meta)), source, -float(rank), view=view)


def repaired(candidate):
    """The candidate with its contacts repaired (fit.contacts); what changed goes to its notes."""
    prog, report = contacts.repair(candidate.program)
    candidate.program = _with_metadata(prog, candidate.program.metadata)
    candidate.notes.extend(report.get("changes", ()))
    return candidate


def regularised(candidate, target=None, check=None):
    """The candidate regularised (freecad_img2cad.regularise) for a model structured like the
    examples; with a `target` mask its IoU is scored again from its fitted camera, and the
    unregularised program kept when that IoU drops by more than REGULARISE_MARGIN.
    `metadata.regularised` records the counts, the IoUs and its status (kept, undone, unchanged)."""
    prog, counts = regularise.regularise(candidate.program)
    record = dict(counts, status="kept" if prog is not candidate.program else "unchanged")
    fit = candidate.program.metadata.get("fit", {})
    if target is not None and record["status"] == "kept" and "camera" in fit:
        iou, _ = fitting.screen(prog, target, [np.asarray(fit["camera"], float)], check)
        record.update(iou_before=fit["iou"], iou=round(iou, 4))
        if iou < fit["iou"] - REGULARISE_MARGIN:
            prog, record["status"] = candidate.program, "undone: the mask IoU dropped"
    candidate.program = _with_metadata(prog, dict(candidate.program.metadata, regularised=record))
    return candidate


def _with_metadata(prog, metadata):
    return program.Program(prog.category, prog.parts, prog.symmetry, dict(metadata))


def _screened(candidate, mode, iou, view):
    candidate.score = iou
    _mark(candidate, {"status": "screened", "mode": mode, "iou": round(iou, 4),
                      "camera": [round(float(v), 4) for v in view]})


def _mark(candidate, fit):
    candidate.program = _with_metadata(candidate.program, dict(candidate.program.metadata, fit=fit))


def _timer(seconds):
    """timer(name) -> a context that adds the seconds it took to seconds[name]."""
    @contextlib.contextmanager
    def span(name):
        mark = time.monotonic()
        try:
            yield
        finally:
            seconds[name] = round(seconds.get(name, 0.0) + time.monotonic() - mark, 4)
    return span
