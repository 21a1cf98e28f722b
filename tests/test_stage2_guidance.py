"""Symmetry guidance: the signed distance of real extruded profiles (arcs, holes, cuts, extents),
a plane or axis found from the estimate itself, guidance that makes hand-made asymmetric programs
(a mirror and a rotation case) more symmetric, deterministically for a seed."""

import math

import numpy as np
import pytest
import torch

from freecad_img2cad import program, structure
from img2cad.stage2 import encoding, guidance

torch.set_num_threads(1)


def _box_loop(x0, y0, x1, y1):
    return program.Loop((x0, y0), (program.Line((x1, y0)), program.Line((x1, y1)), program.Line((x0, y1)),
                                   program.Line((x0, y0))))


def _slab_part(label, instance, origin, profile, extent=program.Extent("one_sided", 20.0), more=()):
    return program.Part(label, instance, (program.Extrusion(program.Plane(origin), profile, extent, "new"),) + tuple(more))


def _sdf(prog, points):
    s = structure.structure_of(prog)
    values = torch.tensor(encoding.encode(prog), dtype=torch.float32)[None]
    return guidance.object_sdf(guidance._Plan(s), values, torch.tensor(points, dtype=torch.float32)[None])[0].numpy()


def test_signed_distance_of_a_plate_with_a_hole_a_rounded_end_and_a_cut():
    # 100 x 40 plate, z 0..20, its right end a half-disc (arc), a round hole at (20, 20), and a cut box
    outer = program.Loop((0.0, 0.0), (program.Line((100.0, 0.0)), program.Arc((100.0, 40.0), 180.0),
                                      program.Line((0.0, 40.0)), program.Line((0.0, 0.0))))
    hole = program.Loop(None, (program.Circle((20.0, 20.0), 5.0),))
    cut = program.Extrusion(program.Plane((0.0, 0.0, 10.0)), program.Profile(_box_loop(50, -5, 60, 45)),
                            program.Extent("one_sided", 20.0), "cut")
    part = _slab_part("top", 0, (0.0, 0.0, 0.0), program.Profile(outer, (hole,)), more=(cut,))
    prog = program.Program("table", (part,))
    program.validate(prog)
    d = _sdf(prog, [[35, 20, 10],  # inside the plate
                    [20, 20, 10],  # centre of the hole: 5 from its wall
                    [115, 20, 10],  # inside the rounded end (radius 20 around (100, 20))
                    [125, 20, 10],  # 5 beyond the arc
                    [30, 20, 25],  # 5 above the top face
                    [55, 20, 15],  # in the cut: 5 to its side walls, 5 to its floor
                    [55, 20, 5]])  # below the cut: still material
    assert d[0] == pytest.approx(-10.0, abs=1e-4)  # top and bottom faces and the hole are 10 away
    assert d[1] == pytest.approx(5.0, abs=1e-4)
    assert d[2] < -4.0
    assert d[3] == pytest.approx(5.0, abs=0.3)  # the arc is sampled along its true circle
    assert d[4] == pytest.approx(5.0, abs=1e-4)
    assert d[5] == pytest.approx(5.0, abs=1e-4)
    assert d[6] == pytest.approx(-5.0, abs=1e-4)


def test_signed_distance_of_extents_joins_several_parts_and_a_tilted_plane():
    """Hand-computed distances: a symmetric-extent top with a joined box, a two-sided round leg,
    and a rail on a plane whose normal is +x (pitch 90: sketch u runs along -z, v along +y)."""
    join = program.Extrusion(program.Plane((0.0, 0.0, 95.0)), program.Profile(_box_loop(40, 0, 60, 40)),
                             program.Extent("one_sided", 10.0), "join")
    top = _slab_part("top", 0, (0.0, 0.0, 100.0), program.Profile(_box_loop(0, 0, 40, 40)),
                     program.Extent("symmetric", 5.0), more=(join,))  # z 95..105
    leg = _slab_part("leg", 0, (20.0, 20.0, 50.0), program.Profile(program.Loop(None, (program.Circle((0.0, 0.0), 10.0),))),
                     program.Extent("two_sided", 30.0, 40.0))  # z 10..80
    rail = program.Part("apron", 0, (program.Extrusion(program.Plane((100.0, 0.0, 0.0), (0.0, 90.0, 0.0)),
                                                       program.Profile(_box_loop(0, 0, 20, 20)),
                                                       program.Extent("one_sided", 30.0), "new"),))
    prog = program.Program("table", (top, leg, rail))
    program.validate(prog)
    cases = [((20, 20, 100), -5.0),  # in the top, 5 from its faces
             ((50, 20, 100), -5.0),  # in the joined box
             ((20, 20, 92), 3.0),  # under the top, above the leg
             ((20, 20, 50), -10.0),  # leg axis: 10 from the round wall
             ((20, 20, 5), 5.0),  # below the leg's far (distance2) end
             ((20, 20, 85), 5.0),  # above the leg's near end
             ((35, 20, 50), 5.0),  # beside the leg
             ((115, 10, -10), -10.0),  # rail centre
             ((115, 10, 5), 5.0),  # above the rail (its sketch u runs down)
             ((95, 10, -10), 5.0)]  # before the rail's start plane
    d = _sdf(prog, [p for p, _ in cases])
    assert d == pytest.approx([v for _, v in cases], abs=1e-3)


def _table(shift_leg=0.0):
    top = _slab_part("top", 0, (0.0, 0.0, 700.0), program.Profile(_box_loop(-400, -300, 400, 300)))
    legs = []
    for k, (x, y) in enumerate([(-350, -250), (350, -250), (-350, 250), (350, 250)]):
        dx = shift_leg if k == 1 else 0.0
        legs.append(_slab_part("leg", k, (x + dx, y, 0.0), program.Profile(program.Loop(None, (program.Circle((0.0, 0.0), 20.0),))),
                               program.Extent("one_sided", 700.0)))
    return program.Program("table", (top,) + tuple(legs), program.Symmetry("reflection", (0, 0, 0), (1, 0, 0)))


def test_reflection_loss_is_zero_for_a_symmetric_program_and_finds_the_plane():
    prog = _table()
    s = structure.structure_of(prog)
    values = torch.tensor(encoding.encode(prog), dtype=torch.float32)[None]
    loss = guidance.SymmetryLoss(s)
    assert float(loss(values)) < 1e-5
    asym = torch.tensor(encoding.encode(_table(120.0)), dtype=torch.float32)[None]
    assert float(loss(asym)) > 1e-3
    origin, normal = loss.frame(values)
    assert abs(float(origin[0, 0])) < 1e-3 and abs(abs(float(normal[0, 0])) - 1.0) < 1e-6 or \
        abs(abs(float(normal[0, 1])) - 1.0) < 1e-6  # the table is symmetric across both vertical planes


def test_guidance_makes_a_hand_made_asymmetric_program_more_symmetric():
    prog = _table(120.0)  # one leg pulled 120 mm outwards
    s = structure.structure_of(prog)
    t = encoding.template(s)
    pairs = [(encoding.template(structure.structure_of(p)), encoding.encode(p)) for p in (_table(), _table(60.0))]
    st = encoding.Standardiser.fit(pairs)
    guide = guidance.Guide(s, t, st)
    z = torch.tensor(st.forward(t, encoding.encode(prog)))[None]
    loss = guidance.SymmetryLoss(s)
    before = float(loss(guide.millimetres(z)))
    moved = z
    for _ in range(5):  # the five guided steps of a 32-step sampling, on a trajectory that stands still
        delta = guide(moved, torch.tensor([0.05]))
        assert delta.abs().max() <= guidance.MAX_MOVE + 1e-6 and (delta[0][~guide.mask] == 0).all()
        moved = moved + delta
    after = float(loss(guide.millimetres(moved)))
    assert after < 0.7 * before, (before, after)  # the five steps remove at least 30 %
    mm = encoding.Standardiser.inverse(st, t, moved[0].numpy())
    assert abs(mm[2, 0, 0] - 350.0) < abs(470.0 - 350.0) - 10.0  # the pulled leg came back towards x = 350
    assert guide(z, torch.tensor([0.9])) is None  # the schedule: no guidance at high noise


def _stool(order, tilt=0.0):
    seat = _slab_part("top", 0, (0.0, 0.0, 450.0), program.Profile(program.Loop(None, (program.Circle((0.0, 0.0), 200.0),))))
    legs = []
    for k in range(order):
        a = 2 * math.pi * k / order + (tilt if k == 0 else 0.0)
        legs.append(_slab_part("leg", k, (150 * math.cos(a), 150 * math.sin(a), 0.0),
                               program.Profile(program.Loop(None, (program.Circle((0.0, 0.0), 15.0),))),
                               program.Extent("one_sided", 450.0)))
    return program.Program("table", (seat,) + tuple(legs), program.Symmetry("rotational", (0, 0, 0), (0, 0, 1), order))


def test_rotational_symmetry_uses_the_structure_order_and_a_vertical_axis():
    prog = _stool(3)
    s = structure.structure_of(prog)
    assert s.symmetry == "rotational" and s.order == 3
    loss = guidance.SymmetryLoss(s)
    values = torch.tensor(encoding.encode(prog), dtype=torch.float32)[None]
    assert float(loss(values)) < 1e-4
    origin, axis = loss.frame(values)
    assert np.allclose(axis[0].numpy(), (0, 0, 1)) and np.allclose(origin[0, :2].numpy(), 0.0, atol=1e-3)
    tilted = torch.tensor(encoding.encode(_stool(3, tilt=0.4)), dtype=torch.float32)[None]
    assert float(loss(tilted)) > 10 * float(loss(values)) + 1e-4
    sym = guidance.symmetry_of(s, encoding.encode(prog))
    assert sym.type == "rotational" and sym.order == 3 and np.allclose(sym.vector, (0, 0, 1))


def test_rotational_guidance_turns_a_misplaced_leg_back():
    prog = _stool(3, tilt=0.4)  # leg 0 turned 0.4 rad away from its place around the axis
    s = structure.structure_of(prog)
    t = encoding.template(s)
    st = encoding.Standardiser.fit([(t, encoding.encode(p)) for p in (_stool(3), _stool(3, tilt=0.2))])
    guide = guidance.Guide(s, t, st)
    z = torch.tensor(st.forward(t, encoding.encode(prog)))[None]
    loss = guidance.SymmetryLoss(s)
    before = float(loss(guide.millimetres(z)))
    for _ in range(5):  # the guided steps of a 32-step sampling
        z = z + guide(z, torch.tensor([0.05]))
    assert float(loss(guide.millimetres(z))) < 0.7 * before
    x, y = encoding.Standardiser.inverse(st, t, z[0].numpy())[1, 0, 0:2]
    assert abs(math.atan2(y, x)) < 0.4 - 0.05  # leg 0 came back towards angle 0


def _tiny_sampler(prog):
    from img2cad.stage2 import examples
    from img2cad.stage2.model import ModelConfig, TrAssembler

    torch.manual_seed(0)
    vocabulary = program.VOCABULARY["table"]
    model = TrAssembler(ModelConfig("table", width=32, heads=2, row_depth=1, global_depth=1, ffn=32, components=4,
                                    vocabulary=vocabulary), torch.randn(len(vocabulary), 384)).eval()
    t = encoding.template(structure.structure_of(prog))
    st = encoding.Standardiser.fit([(t, encoding.encode(p)) for p in (prog, _table(60.0))])
    batch = examples.collate([t], None, torch.zeros(1, 3, model.image.size, model.image.size))
    return model, batch, t, st


def test_guided_sampling_is_deterministic_for_a_seed_and_changes_the_sample():
    from img2cad.stage2 import flow

    prog = _table(120.0)
    s = structure.structure_of(prog)
    model, batch, t, st = _tiny_sampler(prog)

    def draw(seed, guided):
        guide = guidance.Guide(s, t, st, seed=seed) if guided else None
        x = flow.sample(model, batch, steps=6, substeps=2, seed=seed, guide=guide)
        return x, guide

    a, guide = draw(3, True)
    b, _ = draw(3, True)
    plain, _ = draw(3, False)
    assert torch.equal(a, b) and guide.calls > 0
    assert not torch.equal(a, plain) and (a[~batch.mask] == 0).all() and torch.isfinite(a).all()
    assert not torch.equal(a, draw(4, True)[0])


def test_no_symmetry_means_no_guidance():
    prog = program.Program("table", _table().parts)
    with pytest.raises(ValueError, match="reflection or rotational"):
        guidance.SymmetryLoss(structure.structure_of(prog))
    assert guidance.symmetry_of(structure.structure_of(prog), encoding.encode(prog)).type == "none"
