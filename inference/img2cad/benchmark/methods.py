"""The rows of the benchmark tables and how each one turns a test object into a program.

Every row sees what a user's photo would give: the view through server.preprocess (crop
and object mask, GrabCut seeded from the border, never the renderer's mask). The rows that
the product runs go through img2cad.pipeline, the path the server takes, so the benchmark
measures exactly what users get.

Structure source: `Plan.structure` is "predicted" (stage 1, greedy, given the object's true
category, the way `img2cad predict --category` runs) or "gt"; img2cad, guidance-off,
img2cad-fit and the ablations use it, img2cad-gt(-fit) always use the ground truth (the
paper's upper-bound run). Ablations, like the paper's rows ii-v, sample without symmetry
guidance. A "-fit" row ranks its candidates by render-and-compare against the photo's mask
and fits the best (pipeline.rank, `Plan.fit` mode).
"""

import dataclasses
import os
import time
from dataclasses import dataclass, field

from freecad_img2cad import program, structure

from ..stage2 import TEMPERATURE

METHODS = ("img2cad", "img2cad-fit", "img2cad-gt", "img2cad-gt-fit", "guidance-off", "flat", "nosem", "regression",
           "retrieval", "retrieval-fit", "library", "template", "template-fit", "ground-truth")
ABLATIONS = ("flat", "nosem", "regression")
ASSEMBLED = ("img2cad", "img2cad-fit", "img2cad-gt", "img2cad-gt-fit", "guidance-off") + ABLATIONS  # run stage 2
FITTED = ("img2cad-fit", "img2cad-gt-fit", "retrieval-fit", "template-fit")
RETRIEVED = 8  # retrieval-fit: the baseline's nearest programs that the fit ranks
ABLATION_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "weights", "ablations")
DESCRIPTIONS = {
    "img2cad": "Img2CAD: stage 1 structure -> stage 2 with symmetry guidance -> contact repair, unchecked",
    "img2cad-fit": "the product's full path: stage 1 -> stage 2, the shipped library's nearest programs and stage 2 on "
                   "their structures, all contact-repaired, screened against the photo's mask and the best fitted "
                   "(camera and attributes), ranked by mask IoU",
    "img2cad-gt": "stage 2 with the ground-truth structure, guidance on (upper bound)",
    "img2cad-gt-fit": "stage 2 with the ground-truth structure, then fitted to the photo's mask",
    "guidance-off": "Img2CAD without symmetry guidance (paper row v)",
    "flat": "ablation: flat TrAssembler, one transformer over all rows (paper row ii)",
    "nosem": "ablation: hierarchical, no part semantics (paper row iii)",
    "regression": "ablation: regression head instead of the flow (paper row iv)",
    "retrieval": "baseline: the training program whose frontal render is nearest by image embedding (the built-in "
                 "stage-1 CNN features, 2 x 2-pooled, L2-normalised, cosine), as stored",
    "retrieval-fit": "the retrieval baseline's %d nearest programs, screened against the photo's mask, the best "
                     "fitted, ranked by mask IoU" % RETRIEVED,
    "library": "the shipped retrieval library's nearest program (frozen EfficientNet-Lite0 embedding; held-out styles "
               "never in it), as stored",
    "template": "baseline: the category's most frequent training structure with every number averaged over its "
                "programs (their medoid if the mean does not build), whatever the image",
    "template-fit": "the mean template fitted to the photo's mask",
    "ground-truth": "the ground-truth program scored like a prediction: the floor of every metric",
}


@dataclass
class Plan:
    """Everything a worker needs to score objects; picklable."""

    methods: tuple
    structure: str = "predicted"
    steps: int = 32
    samples: int = 1
    seed: int = 0
    temperature: float = TEMPERATURE
    views: int = 2  # img2cad is run on view 0 (frontal) and, when 2, view 1 (arbitrary)
    structure_weights: str = None  # None: the shipped stage-1 weights
    assembler: dict = field(default_factory=dict)  # category -> weights stem (absent: shipped)
    ablations: dict = field(default_factory=dict)  # variant -> {category: stem}; absent rows are skipped
    retrieval: dict = field(default_factory=dict)  # category -> baselines.Retrieval
    templates: dict = field(default_factory=dict)  # category -> Program
    keep_programs: frozenset = frozenset()  # object ids whose predicted programs are returned (figures)
    threads: int = 1
    fit: str = "fast"  # the -fit rows' mode (pipeline.FIT_MODES)


def ablation_stem(variant, category):
    return os.path.join(ABLATION_DIR, "assembler-%s-%s" % (category, variant))


def shipped_ablations(categories):
    """variant -> {category: stem} of the ablation weights present on disk."""
    found = {}
    for variant in ABLATIONS:
        for category in categories:
            stem = ablation_stem(variant, category)
            if os.path.isfile(stem + ".json") and os.path.isfile(stem + ".safetensors"):
                found.setdefault(variant, {})[category] = stem
    return found


class Models:
    """The models one process uses, each loaded once; `core` serves them to img2cad.pipeline."""

    def __init__(self, plan):
        import torch

        from .. import pipeline

        torch.set_num_threads(plan.threads)
        self.plan = plan
        self._predictor = None
        self._assemblers = {}
        self._embedder = None
        self.core = pipeline.Models(lambda: self.predictor, self.assembler)

    @property
    def predictor(self):
        if self._predictor is None:
            from ..stage1 import predictor

            self._predictor = predictor.load_predictor("builtin", self.plan.structure_weights)
        return self._predictor

    @property
    def embed(self):
        if self._embedder is None:
            from .baselines import Embedder

            self._embedder = Embedder(self.predictor)
        return self._embedder

    def assembler(self, category, variant=None):
        stem = self.plan.assembler.get(category) if variant is None else self.plan.ablations[variant][category]
        key = (category, stem)
        if key not in self._assemblers:
            from ..stage2.assembler import load_assembler

            self._assemblers[key] = load_assembler(stem, category)
        return self._assemblers[key]


def available(method, category, plan):
    """False for an ablation without weights for this category (the row is skipped, not failed)."""
    return method not in ABLATIONS or category in plan.ablations.get(method, {})


def views_of(method, plan, n_views):
    return tuple(range(min(plan.views, n_views))) if method in ("img2cad", "img2cad-fit") else (0,)


class Predictor:
    """Predicts programs for one object; caches each view's pre-processing and stage 1's
    structure per view, with its time."""

    def __init__(self, record, truth, models):
        self.record, self.truth, self.models, self.plan = record, truth, models, models.plan
        self._structures, self._prepared = {}, {}

    def prepared(self, view):
        """server.preprocess of the view, as a user's photo: (Prepared, seconds)."""
        if view not in self._prepared:
            from ..server import preprocess

            start = time.perf_counter()
            self._prepared[view] = (preprocess.prepare(self.record.image(view)), time.perf_counter() - start)
        return self._prepared[view]

    def _options(self, **changes):
        from .. import pipeline

        base = pipeline.Options(category=self.record.category, structures=self.plan.samples, steps=self.plan.steps,
                                seed=self.plan.seed, temperature=self.plan.temperature, fit=self.plan.fit)
        return dataclasses.replace(base, **changes)

    def predict(self, method, view):
        """(programs in rank order, possibly none; the structure the first used or None; seconds;
        predicted structure?; note). The benchmark scores the first that builds, as the server
        keeps the first candidate its kernel child can build."""
        from .. import pipeline

        cat = self.record.category
        prepared, seconds = self.prepared(view)
        mask = prepared.mask if prepared.found else None
        start = time.perf_counter()
        if method == "ground-truth":
            return [self.record.program()], self.truth, 0.0, False, None
        if method in ("retrieval", "retrieval-fit"):
            vector = self.models.embed([prepared.image])[0]
            found = self.plan.retrieval[cat].nearest(vector, 1 if method == "retrieval" else RETRIEVED)
            if method == "retrieval":
                prog, source = found[0]
                return [prog], structure.structure_of(prog), seconds + time.perf_counter() - start, True, \
                    "training object " + source
            candidates = [pipeline.Candidate(prog, "retrieval", -k) for k, (prog, _) in enumerate(found)]
            return self._ranked(candidates, mask, start, seconds)
        if method in ("template", "template-fit"):
            prog = self.plan.templates[cat]
            if method == "template":
                return [prog], structure.structure_of(prog), 0.0, True, None
            return self._ranked([pipeline.Candidate(prog, "template", 0.0)], mask, start, seconds)
        if method in ABLATIONS:
            return self._ablation(method, prepared.image, start, seconds)
        given = None
        if method in ("img2cad-gt", "img2cad-gt-fit") or self.plan.structure == "gt":
            given = [self.truth]
        options = {"img2cad": self._options(sources=("structure",), fit="off"),
                   "guidance-off": self._options(sources=("structure",), fit="off", guidance=False),
                   "img2cad-gt": self._options(sources=("structure",), fit="off"),
                   "img2cad-gt-fit": self._options(sources=("structure",)),
                   "library": self._options(sources=("library",), retrieved=1, fit="off"),
                   "img2cad-fit": self._options()}[method]
        try:
            ranked, report = pipeline.predict(self.models.core, prepared.image, mask, options, given=given)
        except (program.ProgramError, ValueError) as e:
            return [], None, seconds + time.perf_counter() - start, given is None, str(e)
        note = "; ".join(report["dropped"] + report["notes"]) or None
        elapsed = seconds + time.perf_counter() - start
        if not ranked:
            return [], None, elapsed, given is None, note
        return [c.program for c in ranked], structure.structure_of(ranked[0].program), elapsed, given is None, note

    def _ranked(self, candidates, mask, start, seconds):
        from .. import pipeline

        candidates = [pipeline.repaired(c) for c in candidates]
        ranked = pipeline.rank(candidates, mask, self.plan.fit)
        return [c.program for c in ranked], structure.structure_of(ranked[0].program), \
            seconds + time.perf_counter() - start, True, None

    def _ablation(self, method, image, start, seconds):
        struct, struct_seconds, predicted = self.structure(image, 0)
        assembler = self.models.assembler(self.record.category, method)
        try:
            progs = assembler.sample(image, struct, n=self.plan.samples, steps=self.plan.steps, guidance=False,
                                     seed=self.plan.seed, temperature=self.plan.temperature)
        except (program.ProgramError, ValueError) as e:
            progs, note = [], str(e)
        else:
            note = "; ".join(assembler.last_report.get("dropped", ())) or None
        return progs, struct, seconds + struct_seconds + time.perf_counter() - start, predicted, note

    def structure(self, image, view):
        """(structure, seconds stage 1 took, predicted?)."""
        if self.plan.structure == "gt":
            return self.truth, 0.0, False
        if view not in self._structures:
            start = time.perf_counter()
            found = self.models.predictor.predict(image, self.record.category)[0].structure
            self._structures[view] = (found, time.perf_counter() - start)
        return self._structures[view] + (True,)
