"""The rows of the benchmark tables and how each one turns a test object into a program.

Structure source: `Plan.structure` is "predicted" (stage 1, greedy, given the object's true
category, the way `img2cad predict --category` runs) or "gt"; img2cad, guidance-off and the
ablations use it, img2cad-gt always uses the ground truth (the paper's upper-bound run).
Ablations, like the paper's rows ii-v, sample without symmetry guidance.
"""

import os
import time
from dataclasses import dataclass, field

from freecad_img2cad import program, structure

from ..stage2 import TEMPERATURE

METHODS = ("img2cad", "img2cad-gt", "guidance-off", "flat", "nosem", "regression", "retrieval", "template",
           "ground-truth")
ABLATIONS = ("flat", "nosem", "regression")
ASSEMBLED = ("img2cad", "img2cad-gt", "guidance-off") + ABLATIONS  # the rows that run stage 2
ABLATION_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "weights", "ablations")
DESCRIPTIONS = {
    "img2cad": "Img2CAD: stage 1 structure -> stage 2 with symmetry guidance",
    "img2cad-gt": "stage 2 with the ground-truth structure, guidance on (upper bound)",
    "guidance-off": "Img2CAD without symmetry guidance (paper row v)",
    "flat": "ablation: flat TrAssembler, one transformer over all rows (paper row ii)",
    "nosem": "ablation: hierarchical, no part semantics (paper row iii)",
    "regression": "ablation: regression head instead of the flow (paper row iv)",
    "retrieval": "baseline: the training program whose frontal render is nearest by image embedding (the built-in "
                 "stage-1 CNN features, 2 x 2-pooled, L2-normalised, cosine), as stored",
    "template": "baseline: the category's most frequent training structure with every number averaged over its "
                "programs (their medoid if the mean does not build), whatever the image",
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
    """The models one process uses, each loaded once."""

    def __init__(self, plan):
        import torch

        torch.set_num_threads(plan.threads)
        self.plan = plan
        self._predictor = None
        self._assemblers = {}
        self._embedder = None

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
    return tuple(range(min(plan.views, n_views))) if method == "img2cad" else (0,)


class Predictor:
    """Predicts programs for one object; caches stage 1's structure per view, with its time."""

    def __init__(self, record, truth, models):
        self.record, self.truth, self.models, self.plan = record, truth, models, models.plan
        self._structures = {}

    def structure(self, view):
        """(structure, seconds stage 1 took, predicted?)."""
        if self.plan.structure == "gt":
            return self.truth, 0.0, False
        if view not in self._structures:
            start = time.perf_counter()
            found = self.models.predictor.predict(self.record.image(view), self.record.category)[0].structure
            self._structures[view] = (found, time.perf_counter() - start)
        return self._structures[view] + (True,)

    def predict(self, method, view):
        """(program or None, structure it used or None, seconds, predicted structure?, note)."""
        cat, image = self.record.category, self.record.image(view)
        if method == "retrieval":
            start = time.perf_counter()
            prog, source = self.plan.retrieval[cat].nearest(self.models.embed([image])[0])
            return prog, structure.structure_of(prog), time.perf_counter() - start, True, "training object " + source
        if method == "ground-truth":
            return self.record.program(), self.truth, 0.0, False, None
        if method == "template":
            prog = self.plan.templates[cat]
            return prog, structure.structure_of(prog), 0.0, True, None
        if method == "img2cad-gt":
            struct, seconds, predicted = self.truth, 0.0, False
        else:
            struct, seconds, predicted = self.structure(view)
        assembler = self.models.assembler(cat, method if method in ABLATIONS else None)
        start = time.perf_counter()
        try:
            progs = assembler.sample(image, struct, n=self.plan.samples, steps=self.plan.steps,
                                     guidance=method in ("img2cad", "img2cad-gt"), seed=self.plan.seed,
                                     temperature=self.plan.temperature)
        except (program.ProgramError, ValueError) as e:
            progs, note = [], str(e)
        else:
            note = "; ".join(assembler.last_report.get("dropped", ())) or None
        seconds += time.perf_counter() - start
        return (progs[0] if progs else None), struct, seconds, predicted, note
