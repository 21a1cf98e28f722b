"""A seed makes a prediction repeatable: the same photo, options and seed give the same programs
in one process — as one warm server answers request after request — whatever ran before, and
in any other process (issue 19: two predicts of the cabinet photo on one server differed).
Needs the shipped stage-1 and storage-furniture stage-2 weights (skipped, saying so, without)."""

import os

import cv2
import numpy as np
import pytest

from freecad_img2cad import program
from img2cad import pipeline as core
from img2cad.fit import fitting
from img2cad.server import pipeline, preprocess

from conftest import EXAMPLES, REPO

WEIGHTS = os.path.join(REPO, "inference", "img2cad", "weights")
NEEDED = [os.path.join(WEIGHTS, n) for n in ("structure-builtin.safetensors", "assembler-storagefurniture.safetensors")]
PHOTO = os.path.join(EXAMPLES, "images", "cabinet.jpg")
MASK = os.path.join(EXAMPLES, "images", "masks", "cabinet.png")

pytestmark = pytest.mark.skipif(not all(map(os.path.exists, NEEDED)),
                                reason="no shipped weights (%s)" % ", ".join(NEEDED))


@pytest.fixture(scope="module")
def photo():
    """The cabinet photo with its true mask as the cut-out's alpha: no GrabCut, no mask head."""
    import torch

    torch.set_num_threads(1)  # as the server runs the models; more threads only fight on a busy machine
    rgb = cv2.cvtColor(cv2.imread(PHOTO), cv2.COLOR_BGR2RGB)
    return preprocess.prepare(rgb, cv2.imread(MASK, cv2.IMREAD_GRAYSCALE) > 127)


def predict(models, photo, seed):
    """Stage 1, stage 2 (4 steps) and the full fit, whose CMA-ES is where chance enters last."""
    options = core.Options(category="storagefurniture", sources=("structure",), steps=4, seed=seed, fit="full")
    ranked, _ = core.predict(models, photo.image, photo.mask, options)
    return [program.to_dict(c.program) for c in ranked]


def test_the_same_seed_gives_the_same_programs_whatever_ran_before(photo):
    models = pipeline.Models()
    first = predict(models, photo, seed=7)
    np.random.seed(123)
    np.random.rand(1000)  # other code drawing from numpy's global generator between requests
    predict(models, photo, seed=8)
    assert predict(models, photo, seed=7) == first
    assert predict(pipeline.Models(), photo, seed=7) == first  # models loaded afresh, as in another server


def test_the_fit_leaves_numpys_global_generator_alone(photo):
    models = pipeline.Models()
    prog = models.assembler("storagefurniture").sample(photo.image, models.predictor().predict(
        photo.image, category="storagefurniture")[0].structure, steps=4, build=False)[0]
    np.random.seed(5)
    expected = np.random.rand(3)
    np.random.seed(5)
    fitting.fit(prog, fitting.target(photo.mask), "fast", seed=0)
    assert np.array_equal(np.random.rand(3), expected)  # cma used to reseed it with the fit's seed


def test_the_photos_object_mask_is_the_same_on_every_call():
    """GrabCut's k-means draws from OpenCV's per-thread generator: unseeded, a server's first
    mask of a photo differed from its later ones, and so did the programs fitted to it."""
    rgb = cv2.cvtColor(cv2.imread(PHOTO), cv2.COLOR_BGR2RGB)
    first = preprocess.object_mask(rgb)
    cv2.setRNGSeed(99)  # whatever drew from that generator in between
    cv2.kmeans(np.random.default_rng(0).random((50, 2), dtype=np.float32), 3, None,
               (cv2.TERM_CRITERIA_MAX_ITER, 5, 0), 1, cv2.KMEANS_RANDOM_CENTERS)
    assert np.array_equal(preprocess.object_mask(rgb), first)


def test_only_the_best_candidates_are_regularised_as_many_as_asked(photo):
    """Regularising costs up to 0.5 s a program: only those a caller may build are done."""
    options = core.Options(category="storagefurniture", sources=("library",), retrieved=4, regularise=2)
    models = core.Models(pipeline.predictor_loader(None), pipeline.assembler_loader(None))  # with the library
    ranked, report = core.predict(models, photo.image, photo.mask, options)
    assert ["regularised" in c.program.metadata for c in ranked] == [True, True, False, False]
    assert report["seconds"]["regularise"] > 0
