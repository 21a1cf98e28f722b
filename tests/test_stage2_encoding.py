"""Programs <-> TrAssembler rows: exact round trips, masks that follow the structure only,
and the per-category standardisation."""

import numpy as np
import pytest

from freecad_img2cad import program, structure
from img2cad.data import sample
from img2cad.stage2 import encoding


def _programs(category, n=6):
    return [sample.draw_program(category, seed)[1] for seed in range(n)]


@pytest.mark.parametrize("category", program.CATEGORIES)
def test_encode_then_decode_gives_the_same_program(category):
    for prog in _programs(category):
        s = structure.structure_of(prog)
        values = encoding.encode(prog)
        back = encoding.decode(s, values, symmetry=prog.symmetry)
        program.validate(back)
        assert np.abs(encoding.encode(back) - values).max() < 1e-4
        for a, b in zip(prog.parts, back.parts):
            for ea, eb in zip(a.extrusions, b.extrusions):
                assert np.allclose(ea.plane.matrix, eb.plane.matrix, atol=1e-6)
                assert ea.extent.type == eb.extent.type and ea.operation == eb.operation
                assert abs(ea.extent.distance - eb.extent.distance) < 1e-5


def test_the_mask_comes_from_the_structure_and_covers_every_number():
    for prog in _programs("chair") + _programs("storagefurniture"):
        t = encoding.template(structure.structure_of(prog))
        values = encoding.encode(prog)
        assert values.shape == t.mask.shape
        assert not values[~t.mask].any()  # nothing outside the mask
        assert (t.mask.any(-1) == np.isin(t.commands, [encoding.EXT, encoding.LINE, encoding.ARC, encoding.CIRCLE])).all()


def test_distance2_is_predicted_only_for_two_sided_extents():
    text = "@category table\n\n# top 0\n<SOL>\nR\nE two_sided\n\n# leg 0\n<SOL>\nR\nE symmetric\n"
    t = encoding.template(structure.parse(text))
    assert t.mask[0, 0, 10] and not t.mask[1, 0, 10]
    assert t.mask[0, 0, :10].all() and t.mask[0, 2, :3].all() and not t.mask[0, 1].any()
    paths = encoding.attribute_paths(structure.parse(text))
    assert paths[(0, 0, 10)] == "parts[0].extrusions[0].extent.distance2"
    assert paths[(1, 2, 2)] == "parts[1].extrusions[0].profile.outer.curves[0].radius"
    assert len(paths) == int(t.mask.sum())


def test_standardiser_round_trip_and_statistics():
    progs = _programs("table", 10)
    pairs = [(encoding.template(structure.structure_of(p)), encoding.encode(p)) for p in progs]
    st = encoding.Standardiser.fit(pairs)
    z = np.concatenate([st.forward(t, v)[t.commands == encoding.LINE][:, :2] for t, v in pairs])
    assert abs(z.mean()) < 1e-6 and abs(z.std() - 1.0) < 1e-3  # line ends standardised
    for t, v in pairs:
        assert np.allclose(st.inverse(t, st.forward(t, v)), v, atol=1e-3)
    again = encoding.Standardiser.from_dict(st.to_dict())
    assert np.allclose(again.mean, st.mean, atol=1e-6)
    with pytest.raises(ValueError, match="6 x 11"):
        encoding.Standardiser([[0.0]], [[1.0]])


def test_decode_repairs_degenerate_numbers_into_a_valid_frame():
    prog = _programs("table", 1)[0]
    s = structure.structure_of(prog)
    values = encoding.encode(prog)
    values[0, 0, 3:9] = 0.0  # no normal, no x-axis
    values[0, 0, 9] = -5.0  # negative distance
    back = encoding.decode(s, values)
    e = back.parts[0].extrusions[0]
    assert np.allclose(e.plane.normal, (0, 0, 1)) and e.extent.distance == 5.0
