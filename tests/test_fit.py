"""The fit to the photo: the camera found from a mask, a stretched object brought back to the
shape that drew the mask, links and symmetry kept, every answer valid, a cancel obeyed,
and a photo without an object mask answered unfitted instead of crashing."""

import numpy as np
import pytest

from freecad_img2cad import parameters, program
from img2cad import kernel, metrics, pipeline, scoring
from img2cad.data import sample
from img2cad.fit import fitting, moves, raster
from img2cad.server import camera


def styled(category, style):
    for seed in range(200):
        found, prog = sample.draw_program(category, seed)
        if found == style:
            return prog
    raise AssertionError("no %s %s in 200 draws" % (category, style))


def photo_mask(prog, azimuth=30.0, elevation=20.0, fov=40.0):
    """The mask a photo of `prog` would give, drawn at the fit's resolution."""
    scene = raster.Scene.of(prog)
    centre, radius = camera.sphere(scene.vertices)
    return raster.rasterize(scene, camera.camera(centre, radius, azimuth, elevation, fov, fitting.SIDE), fitting.SIDE)


def stretched(prog, log_scale):
    m = moves.Moves(prog)
    x = m.zero()
    x[:3] = log_scale
    return m.program(x)


def chamfer(a, b):
    return metrics.chamfer_paper(scoring.mesh_of(a).mesh, scoring.mesh_of(b).mesh)


def test_the_camera_search_finds_the_view_of_a_mask():
    prog = styled("table", "dining")
    problem = fitting.Problem(prog, photo_mask(prog, azimuth=-40.0, elevation=25.0))
    view, iou = problem.camera_search()
    assert iou > 0.94  # thin legs at 128 px: the true view itself scores 0.958
    off = (view[0] + 40.0) % 180.0
    assert min(off, 180.0 - off) < 15.0  # the true azimuth, or its mirror image (the same silhouette)
    assert abs(view[1] - 25.0) < 10.0


def test_a_coarse_screen_searched_on_finds_the_camera_as_well_as_the_full_search():
    prog = styled("chair", "dining")
    mask = photo_mask(prog, azimuth=-35.0, elevation=18.0)
    start = [np.array([-20.0, 30.0, 40.0, 0.0, 0.0, 0.0])]  # a library bank's view: near, not on
    full, _ = fitting.screen(prog, mask, start)
    coarse, view = fitting.screen(prog, mask, start, coarse=True)
    refined, _ = fitting.refined(prog, mask, view)
    assert coarse <= refined and refined >= full - 0.01


@pytest.mark.parametrize("category, style", [("table", "dining"), ("storagefurniture", "bookcase")])
def test_a_stretched_object_is_fitted_back_towards_the_shape_that_drew_the_mask(category, style):
    truth = styled(category, style)
    candidate = stretched(truth, (0.35, 0.0, 0.0))  # 42 % too wide
    fitted = fitting.fit(candidate, photo_mask(truth), "fast")
    floor = chamfer(truth, truth)  # the sampling floor: identical shapes score this
    assert fitted.iou > fitted.start_iou
    assert chamfer(fitted.program, truth) - floor <= 0.5 * (chamfer(candidate, truth) - floor)


def test_links_symmetry_and_validity_survive_the_fit():
    truth = styled("chair", "dining")
    candidate = stretched(truth, (0.0, 0.2, -0.15))
    fitted = fitting.fit(candidate, photo_mask(truth), "fast")
    assert fitted.program is not candidate
    program.validate(fitted.program)
    built = kernel.build(fitted.program)
    assert built.solid.isValid()

    def links(prog):  # the copies' formulas; a named dimension's (reading the model sheet) may change its constant
        plan = parameters.plan(prog)
        return [(c.alias, c.formula) for sheet in plan.parts for c in sheet.cells
                if c.formula and plan.model_sheet + "." not in c.formula]

    assert links(fitted.program) == links(candidate)  # every copy still follows its first instance
    mesh = scoring.mesh_of(fitted.program).mesh
    assert scoring.sym_chamfer_lr(mesh) < 0.06  # still mirror-symmetric (a perfect mirror scores the sampling floor)


def test_a_cancel_stops_the_fit():
    truth = styled("chair", "dining")
    calls = []

    def check():
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt("cancelled")

    with pytest.raises(KeyboardInterrupt):
        fitting.fit(stretched(truth, (0.2, 0.0, 0.0)), photo_mask(truth), "full", check=check)
    assert len(calls) == 3


def test_a_photo_without_an_object_mask_is_answered_unfitted():
    with pytest.raises(fitting.FitError, match="no object mask"):
        fitting.target(np.zeros((64, 64), bool))
    prog = styled("table", "dining")
    for mask in (None, np.zeros((512, 512), bool)):
        ranked = pipeline.rank([pipeline.Candidate(prog, "library", 0.0)], mask, "fast")
        assert ranked[0].program.metadata["fit"]["status"].startswith("unfitted")
        assert ranked[0].program is not None


def test_candidates_are_ranked_by_how_well_they_fit_and_say_so():
    truth = styled("table", "dining")
    wrong = styled("table", "coffee")
    mask = photo_mask(truth)
    ranked = pipeline.rank([pipeline.Candidate(wrong, "library", 0.0), pipeline.Candidate(truth, "library", -1.0)],
                           mask, "fast")
    assert ranked[0].program.parts == truth.parts  # the prior choice gave way to a better silhouette
    fit = ranked[0].program.metadata["fit"]
    assert fit["status"] == "screened" and fit["iou"] > ranked[1].program.metadata["fit"]["iou"]
    assert ranked[0].score >= ranked[1].score
    close = pipeline.rank([pipeline.Candidate(stretched(truth, (0.03, 0, 0)), "library", 0.0),
                           pipeline.Candidate(truth, "library", -1.0)], mask, "fast")
    assert close[0].program.parts == truth.parts  # a slightly better silhouette wins too: no bonus for the prior
    first, second = pipeline.Candidate(truth, "library", 0.0), pipeline.Candidate(truth, "library", -1.0)
    assert pipeline.rank([first, second], mask, "fast")[0] is first  # an exact tie keeps the prior order
    full = pipeline.rank([pipeline.Candidate(stretched(truth, (0.3, 0, 0)), "library", 0.0)], mask, "full")
    assert full[0].program.metadata["fit"]["status"] == "fitted"
    assert full[0].program.metadata["fit"]["iou"] >= full[0].program.metadata["fit"]["start_iou"] + pipeline.FIT_GAIN
    program.from_dict(program.to_dict(ranked[0].program))  # the metadata is a valid program field
