"""Structure metrics on hand-made cases."""
import pytest

from freecad_img2cad import structure
from img2cad.stage1 import metrics

TRUTH = structure.parse("@category table\n@symmetry reflection\n# top 0\n<SOL>\nL\nL\nL\nL\nE\n\n"
                        "# leg 0\n<SOL>\nR\nE\n\n# leg 1\n<SOL>\nR\nE\n")
# one leg missing, the top's loop has an arc, symmetry missed
WRONG = structure.parse("@category table\n# top 0\n<SOL>\nL\nA\nL\nL\nE\n\n# leg 0\n<SOL>\nR\nE\n")


def test_metrics_of_one_right_and_one_wrong_prediction():
    m = metrics.structure_metrics([TRUTH, WRONG], [TRUTH, TRUTH])
    assert m["n"] == 2 and m["exact"] == 0.5 and m["part_count"] == 0.5
    assert m["category"] == 1.0 and m["symmetry"] == 0.5
    assert m["label_set"] == 1.0 and m["label_counts"] == 0.5  # WRONG has both labels, one leg too few
    assert m["part_commands"] == pytest.approx(4 / 6, abs=1e-4)  # top_0 differs, leg_1 is missing
    # command tokens per true part: top 7 (op, SOL, 4 curves, E), 6 of them right in WRONG; each leg 4
    assert m["command_tokens"] == pytest.approx((15 + 6 + 4) / 30, abs=1e-4)
    assert m["labels"]["leg"] == {"precision": 1.0, "recall": 0.75, "true_instances": 4}
    assert m["labels"]["top"] == {"precision": 1.0, "recall": 1.0, "true_instances": 2}


def test_an_extra_label_lowers_its_precision():
    extra = structure.parse("@category table\n@symmetry reflection\n# top 0\n<SOL>\nL\nL\nL\nL\nE\n\n"
                            "# leg 0\n<SOL>\nR\nE\n\n# leg 1\n<SOL>\nR\nE\n\n# shelf 0\n<SOL>\nR\nE\n")
    m = metrics.structure_metrics([extra], [TRUTH])
    assert m["exact"] == 0.0 and m["part_count"] == 0.0 and m["part_commands"] == 1.0
    assert m["label_set"] == 0.0 and m["label_counts"] == 0.0
    assert m["labels"]["shelf"] == {"precision": 0.0, "recall": None, "true_instances": 0}


def test_mismatched_lists_are_refused():
    with pytest.raises(ValueError, match="equally many"):
        metrics.structure_metrics([TRUTH], [])
