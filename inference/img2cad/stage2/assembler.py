"""Stage 2's interface: image + structure -> programs with every continuous attribute.

    assembler = load_assembler(category="chair")
    programs = assembler.sample(image, structure, n=4)

Each returned program is in the object frame (z-up, mm, floor at z = 0, footprint centred),
validated and built by the kernel; samples that fail either are dropped and counted in the
log, never returned; profiles whose sampled loops cross themselves or run clockwise are
repaired first (see repair.py; counted in `last_report`). `metadata["uncertainty"]` maps attribute paths to their standard
deviation over the n samples; `metadata["models"]["assembler"]` names the weights.
"""

import logging

import numpy as np

from freecad_img2cad import program

from .. import kernel
from . import encoding, examples, flow, repair, weights
from . import guidance as symmetry

log = logging.getLogger(__name__)


class Assembler:
    def __init__(self, model, standardiser, shift, meta):
        self.model = model
        self.standardiser = standardiser
        self.shift = shift
        self.meta = meta
        self.category = model.config.category
        self.size = model.image.size
        self.last_report = {}  # what the last sample() call did: samples drawn, dropped and why, guidance

    def sample(self, image, structure, n=1, steps=32, guidance=True, seed=0):
        """Up to n valid programs (fewer when samples fail to validate or build)."""
        if structure.category not in (None, self.category):
            raise ValueError("the structure is a %s, these weights are for %s" % (structure.category, self.category))
        if n < 1 or steps < 1:
            raise ValueError("n and steps must be at least 1")
        template = encoding.template(structure, self.category)
        picture = examples.square_image(image, self.size)
        batch = examples.collate([template] * n, None, [picture] * n)
        guide = None
        if guidance and structure.symmetry != "none":
            guide = symmetry.Guide(structure, template, self.standardiser, seed=seed)
        x = flow.sample(self.model, batch, steps=steps, shift=self.shift, seed=seed, guide=guide)
        values = [self.standardiser.inverse(template, x[k].numpy()) for k in range(n)]
        programs, dropped, repaired = [], [], 0
        for k, v in enumerate(values):
            try:
                prog, fixed = self._program(structure, v)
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
        spread = _uncertainty(structure, [values[k] for k, _ in programs])
        out = []
        for _k, prog in programs:
            meta = {"models": {"assembler": self.meta["id"]}, "uncertainty": spread}
            out.append(program.Program(prog.category, prog.parts, prog.symmetry, meta))
        return out

    def _program(self, structure, values):
        prog = encoding.decode(structure, values, self.category, symmetry.symmetry_of(structure, values))
        prog, fixed = repair.repair(prog)
        built = kernel.build(prog)
        box = built.solid.BoundingBox()
        centre = ((box.xmin + box.xmax) / 2.0, (box.ymin + box.ymax) / 2.0, box.zmin)
        return program.transformed(prog, translation=tuple(-c for c in centre)), fixed


def _uncertainty(structure, values):
    """Attribute path -> std (mm or degrees) over the samples; 0 for a single sample."""
    stack = np.stack(values)
    std = stack.std(axis=0)
    return {path: float(round(std[i, j, c], 6)) for (i, j, c), path in encoding.attribute_paths(structure).items()}


def load_assembler(path=None, category=None):
    """The assembler of `path` (a weights stem), or the shipped default weights of `category`."""
    if path is None:
        if category is None:
            raise ValueError("load_assembler needs a weights path or a category")
        examples.check_category(category)
        path = weights.default_stem(category)
    model, standardiser, shift, meta = weights.load(path, category)
    return Assembler(model, standardiser, shift, meta)
