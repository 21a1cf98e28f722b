"""Analysis by synthesis: a candidate program and its camera fitted to the photo's object mask.

The objective is the mask IoU of the candidate's silhouette (fit.raster, no CadQuery) plus a
prior that keeps the attributes near the candidate: PRIOR_WEIGHT x the mean squared
standardised move (fit.moves: object scale, and each linked group's scale and position, the
copies following their first instance). The steps:
1. the camera: a grid over the whole circle of azimuths and three elevations, then a
   pattern search with shrinking steps around the best (azimuth, elevation, field of view);
2. the attributes and the camera together: CMA-ES (`cma`) in the standardised space, from
   the candidate and that camera, within an evaluation budget;
3. the fitted program is written out (moves.program), its contacts repaired (fit.contacts)
   and its silhouette drawn again from the program itself: that IoU is the one reported and
   ranked on, so what the user gets is what was scored.
`check()` is called between evaluation batches: a cancel or a time limit stops the fit.
"""

import dataclasses
import functools
import time
from dataclasses import dataclass

import cv2
import numpy as np

from freecad_img2cad import program

from ..server import camera as photo_camera
from . import contacts, moves, raster, viewpoint

SIDE = 128  # px: the mask and the silhouettes are compared at this size
PRIOR_WEIGHT = 0.05  # IoU traded for one standard deviation of mean move
PATTERN_STEPS = (16.0, 8.0, 8.0)  # first pattern-search steps of azimuth, elevation, fov (deg)
PATTERN_MIN_STEP = 1.0
COARSE_MIN_STEP = 4.0  # a coarse screen stops here; pipeline.rank refines only its best few to PATTERN_MIN_STEP
SEARCH_KEEP = 2  # grid starts that the pattern search improves
BUDGETS = {"fast": 160, "full": 480}  # CMA-ES evaluations per fitted candidate
POPULATION = 12
CMA_SIGMA = 0.5  # first step, in prior standard deviations


class FitError(ValueError):
    """The photo gives nothing to fit to (no object mask)."""


@dataclass
class Fitted:
    program: object  # the fitted Program (contacts repaired)
    iou: float  # of the fitted program's own silhouette with the mask
    start_iou: float  # of the candidate as it came, under the fitted camera search's best view
    camera: dict  # renders.camera_dict at SIDE px with the 2-D fit folded into its intrinsics
    view: tuple  # the six viewpoint numbers (viewpoint.NAMES)
    evaluations: int
    seconds: float
    repairs: list  # what contact repair changed


def target(mask, side=SIDE):
    """The photo's object mask at `side` px (area-averaged), or FitError when it is empty."""
    mask = np.asarray(mask, bool)
    if not mask.any():
        raise FitError("the photo has no object mask to fit to (nothing stood out from the background)")
    cover = cv2.resize(mask.astype(np.float32), (side, side), interpolation=cv2.INTER_AREA)
    small = cover >= 0.5
    return small if small.any() else cover > 0


def iou(a, b):
    union = np.count_nonzero(a | b)
    return np.count_nonzero(a & b) / union if union else 0.0


class Problem:
    """One candidate against one mask: silhouettes of (viewpoint, moves) pairs."""

    def __init__(self, prog, mask, check=None):
        self.prog, self.mask, self.check = prog, mask, check or (lambda: None)
        self.box = mask_box(mask)
        self.scene = raster.Scene.of(prog)
        self.centre, self.radius = photo_camera.sphere(self.scene.vertices)
        self.evaluations = 0

    @functools.cached_property
    def moves(self):
        """The free attributes; made on first use: a screen never moves anything."""
        return moves.Moves(self.prog)

    @functools.cached_property
    def sigmas(self):
        return self.moves.sigmas()

    @functools.cached_property
    def vertex_part(self):
        owner = np.zeros(len(self.scene.vertices), np.int64)
        owner[self.scene.triangles.ravel()] = np.repeat(self.scene.part_of_triangle, 3)
        return owner

    def posed(self, x):
        """The scene's vertices under the moves `x` (each part's affine)."""
        if not np.any(x):
            return self.scene.vertices
        a = self.moves.affines(x)[self.vertex_part]
        return np.einsum("nij,nj->ni", a[:, :, :3], self.scene.vertices) + a[:, :, 3]

    def silhouette(self, view, x=None, scene=None):
        scene = scene or self.scene
        vertices = scene.vertices if x is None else self.posed(x)
        cam = viewpoint.fitted(viewpoint.look(self.centre, self.radius, view, SIDE), vertices, self.box, view, SIDE)
        if cam is None:
            return np.zeros_like(self.mask), None
        self.evaluations += 1
        if self.evaluations % 32 == 0:
            self.check()
        posed = raster.Scene(vertices, scene.triangles, scene.part_of_triangle) if x is not None else scene
        return raster.rasterize(posed, cam, SIDE), cam

    def score(self, view, x=None):
        return iou(self.silhouette(view, x)[0], self.mask)

    def objective(self, z):
        """Cost of a standardised vector: six viewpoint entries (in viewpoint.SIGMAS), then the moves."""
        view = viewpoint.clipped(self.view0 + z[:6] * viewpoint.SIGMAS)
        moved = z[6:]
        prior = float(np.mean(moved ** 2)) if len(moved) else 0.0
        return (1.0 - self.score(view, moved * self.sigmas)) + PRIOR_WEIGHT * prior

    def camera_search(self, starts=None, steps=PATTERN_STEPS, min_step=PATTERN_MIN_STEP):
        """The viewpoint whose silhouette of the unmoved candidate best covers the mask: the
        best SEARCH_KEEP starts, each improved by a pattern search whose `steps` halve down to `min_step`."""
        scored = sorted(((self.score(v), tuple(v)) for v in (starts or viewpoint.grid())), reverse=True)
        found = [self._pattern(np.array(view), value, steps, min_step) for value, view in scored[:SEARCH_KEEP]]
        best, best_iou = max(found, key=lambda f: f[1])
        return best, best_iou

    def _pattern(self, best, best_iou, steps, min_step):
        steps = list(steps)
        while max(steps) >= min_step:
            moved = False
            for axis in range(3):
                for sign in (1.0, -1.0):
                    trial = best.copy()
                    trial[axis] += sign * steps[axis]
                    trial = viewpoint.clipped(trial)
                    value = self.score(trial)
                    if value > best_iou:
                        best_iou, best, moved = value, trial, True
            if not moved:
                steps = [s / 2.0 for s in steps]
        return best, best_iou

    def refine(self, view, budget, seed=0):
        """(viewpoint, moves) after CMA-ES in two phases: the viewpoint and the object's size
        first (a third of the budget: they explain most of a silhouette), then every entry."""
        self.view0 = np.asarray(view, float)
        dims = 6 + self.moves.dims
        z = np.zeros(dims)
        for share, free in ((1 / 3, 9), (2 / 3, dims)):
            z = self._cma(z, free, max(POPULATION, int(budget * share)), seed)
        return viewpoint.clipped(self.view0 + z[:6] * viewpoint.SIGMAS), z[6:] * self.sigmas

    def _cma(self, z, free, budget, seed):
        """The best vector found by CMA-ES from `z`, moving its first `free` entries (diagonal
        covariance: the entries are standardised and mostly independent). Its draws come from a
        generator of its own (the very stream cma's `seed` option gave), not numpy's global one,
        which cma would reseed and which any other code in the process may advance."""
        import cma

        def cost(head):
            return self.objective(np.r_[head, z[free:]])

        es = cma.CMAEvolutionStrategy(z[:free], CMA_SIGMA, {
            "popsize": POPULATION, "maxfevals": budget, "randn": np.random.RandomState(seed + 1).randn,
            "seed": np.nan, "verbose": -9, "bounds": [-3.0, 3.0], "CMA_diagonal": True})
        best = (cost(z[:free]), z[:free])
        while not es.stop():
            heads = es.ask()
            costs = [cost(np.asarray(h)) for h in heads]
            es.tell(heads, costs)
            k = int(np.argmin(costs))
            if costs[k] < best[0]:
                best = (costs[k], np.asarray(heads[k]))
        return np.r_[best[1], z[free:]]

    def result(self, view, x, start_iou, started):
        """The Fitted answer: the program of the moves, contacts repaired, scored as itself."""
        try:
            prog = self.moves.program(x)
        except program.ProgramError:  # a move made a loop illegal: keep the candidate's numbers
            prog, x = self.prog, np.zeros_like(x)
        repaired, report = contacts.repair(prog)
        scene = raster.Scene.of(repaired)
        drawn, cam = self.silhouette(view, scene=scene)
        return Fitted(repaired, iou(drawn, self.mask), start_iou, cam, tuple(float(v) for v in view),
                      self.evaluations, time.monotonic() - started, list(report.get("changes", ())))


def mask_box(mask):
    """(x0, y0, x1, y1) pixel box of a non-empty mask, the target of the 2-D box fit."""
    ys, xs = np.nonzero(mask)
    return float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)


def fit(prog, mask, mode="fast", starts=None, check=None, seed=0):
    """Fitted `prog` to `mask` (a bool image at SIDE px, see `target`). `starts`: viewpoints
    to start the camera search from (another candidate's, the library bank's best) instead
    of the whole grid."""
    started = time.monotonic()
    problem = Problem(prog, mask, check)
    view, start_iou = problem.camera_search(starts)
    unmoved = problem.result(view, np.zeros(problem.moves.dims), start_iou, started)
    if mode not in BUDGETS:
        return unmoved
    moved = problem.result(*problem.refine(view, BUDGETS[mode], seed), start_iou, started)
    return moved if moved.iou > unmoved.iou else dataclasses.replace(unmoved, seconds=moved.seconds,
                                                                     evaluations=moved.evaluations)


def screen(prog, mask, starts=None, check=None, coarse=False):
    """(IoU, viewpoint) of the candidate as it is, under its best camera from `starts` (None:
    the whole grid): the cheap first pass that decides which candidates are worth a full fit.
    `coarse` stops the camera search at COARSE_MIN_STEP."""
    min_step = COARSE_MIN_STEP if coarse else PATTERN_MIN_STEP
    return Problem(prog, mask, check).camera_search(starts, min_step=min_step)[::-1]


def refined(prog, mask, view, check=None):
    """screen() from a coarse screen's `view`, its search going on from COARSE_MIN_STEP / 2."""
    steps = tuple(s * COARSE_MIN_STEP / (2.0 * PATTERN_STEPS[0]) for s in PATTERN_STEPS)
    return Problem(prog, mask, check).camera_search([view], steps)[::-1]
