"""Stage 2's interface: image + structure -> programs with every continuous attribute.

    assembler = load_assembler(category="chair")
    programs = assembler.sample(image, structure, n=4)

Each returned program is in the object frame (z-up, mm, floor at z = 0, footprint centred),
validated and (unless the caller builds it itself) built by the kernel; samples that fail
either are dropped and counted in the log, never returned; profiles whose sampled loops cross
themselves or run clockwise are repaired first (see repair.py; counted in `last_report`).
The programs come most typical first (minimum Bayes risk: the smallest mean distance to the
other valid samples in standardised attribute space), so one program the caller keeps is the
consensus of the n samples rather than the luck of one draw. `metadata["uncertainty"]` maps
attribute paths to their standard deviation over the valid samples;
`metadata["models"]["assembler"]` names the weights.
"""

import logging
import os

import numpy as np

from freecad_img2cad import program

from . import TEMPERATURE, encoding, examples, flow, inputs, repair, weights
from . import guidance as symmetry

log = logging.getLogger(__name__)


class Assembler:
    def __init__(self, model, standardiser, shift, meta, encoder=None):
        """`encoder`: an efficientnet.Encoder already loaded, for weights on its features (else
        they load their own on the first photo); other weights ignore it."""
        self.model = model
        self.standardiser = standardiser
        self.shift = shift
        self.meta = meta
        self.category = model.config.category
        self.inputs = inputs.for_config(model.config, encoder)
        self.last_report = {}  # what the last sample() call did: samples drawn, dropped and why, guidance

    def sample(self, image, structure, n=1, steps=32, guidance=True, seed=0, on_step=None, build=True,
               temperature=TEMPERATURE):
        """Up to n valid programs, most typical first (fewer when samples fail to validate or build).
        `temperature` scales the starting noise (flow.sample; the regression head ignores it).

        `on_step(i, steps)` is called after each sampling step; an exception it raises stops
        the sampling and propagates (how a server cancels). `build=False` only validates: for
        callers that build the programs anyway, in a child process guarded against OCCT
        hangs, instead of a second, unguarded build here."""
        if structure.category not in (None, self.category):
            raise ValueError("the structure is a %s, these weights are for %s" % (structure.category, self.category))
        if n < 1 or steps < 1:
            raise ValueError("n and steps must be at least 1")
        template = encoding.template(structure, self.category)
        picture = self.inputs.of_photos([image])  # the frozen encoder, if any, runs once per photo
        batch = examples.collate([template] * n, None, picture[[0] * n])
        guide = None
        if guidance and structure.symmetry != "none":
            guide = symmetry.Guide(structure, template, self.standardiser, seed=seed)
        x = flow.sample(self.model, batch, steps=steps, shift=self.shift, seed=seed, guide=guide, on_step=on_step,
                        temperature=temperature)
        standardised = [x[k].numpy() for k in range(n)]
        values = [self.standardiser.inverse(template, z) for z in standardised]
        programs, dropped, repaired = [], [], 0
        for k, v in enumerate(values):
            try:
                prog, fixed = self._program(structure, v, build)
                programs.append((k, prog))
                repaired += fixed
            except (program.ProgramError, ValueError) as e:  # KernelError is a ProgramError
                dropped.append("sample %d: %s" % (k, e))
        if dropped:
            log.warning("%d of %d samples dropped (invalid or unbuildable): %s", len(dropped), n, "; ".join(dropped))
        self.last_report = {"samples": n, "dropped": dropped, "repaired_profiles": repaired,
                            "guided_steps": guide.calls if guide else 0}
        if not programs:
            return []
        kept = [k for k, _ in programs]
        order = typical_first([standardised[k] for k in kept], template.mask)
        spread = _uncertainty(structure, [values[k] for k in kept])
        meta = {"models": {"assembler": self.meta["id"]}, "uncertainty": spread}
        return [program.Program(prog.category, prog.parts, prog.symmetry, meta)
                for prog in (programs[i][1] for i in order)]

    def _program(self, structure, values, build):
        """The sample's program, repaired, checked and moved to the object frame (the box of
        its solid material: floor at z = 0, footprint centred)."""
        prog = encoding.decode(structure, values, self.category, symmetry.symmetry_of(structure, values))
        prog, fixed = repair.repair(prog)
        program.validate(prog)
        lo, hi = program.bounding_box(prog)
        prog = program.transformed(prog, translation=(-(lo[0] + hi[0]) / 2.0, -(lo[1] + hi[1]) / 2.0, -lo[2]))
        if build:
            from .. import kernel  # here, not at the top: a server that builds elsewhere never loads CadQuery

            kernel.build(prog)
        return prog, fixed


def typical_first(samples, mask):
    """Indices of `samples` (standardised [P, R, A] arrays) by ascending mean distance to the
    others over the predicted entries `mask`: the minimum-Bayes-risk order. Ties (and a single
    sample) keep the sampling order."""
    flat = np.stack([s[mask] for s in samples]).astype(np.float64)
    if len(flat) < 2:
        return list(range(len(flat)))
    distance = np.sqrt(((flat[:, None, :] - flat[None, :, :]) ** 2).sum(-1))
    risk = distance.sum(1) / (len(flat) - 1)
    return sorted(range(len(flat)), key=lambda i: (risk[i], i))


def _uncertainty(structure, values):
    """Attribute path -> std (mm or degrees) over the samples; 0 for a single sample."""
    stack = np.stack(values)
    std = stack.std(axis=0)
    return {path: float(round(std[i, j, c], 6)) for (i, j, c), path in encoding.attribute_paths(structure).items()}


def load_assembler(path=None, category=None, encoder=None):
    """The assembler of `path` — a weights stem (or its .json or .safetensors), or a folder of
    per-category weights, whose `category` ones are taken — or the shipped weights of `category`.
    `encoder`: an efficientnet.Encoder the process has loaded already, shared by weights on its
    features (which must have been trained on its weights' features: a WeightsError otherwise)."""
    if path is not None and os.path.isdir(path):
        if category is None:
            raise ValueError("a folder of assembler weights needs a category to choose from it")
        path = weights.stem_in_folder(path, category)
    if path is None:
        if category is None:
            raise ValueError("load_assembler needs a weights path or a category")
        examples.check_category(category)
        path = weights.default_stem(category)
    model, standardiser, shift, meta = weights.load(path, category, encoder.id if encoder else None)
    return Assembler(model, standardiser, shift, meta, encoder)
