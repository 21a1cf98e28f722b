"""Example programs redrawn in the forms the procedural generator (inference/img2cad/data) writes.

Standard library and freecad_img2cad only, so the venv tests and the freecadcmd tests load the same programs.
"""

import math
import os

from freecad_img2cad import program

EXAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "examples")
COLUMN = (0.0, -39.0)  # where the generator's footprint centring puts the column axis (the back sticks out behind)


def office_chair():
    """The example office chair with its base drawn as the generator draws it: the whole chair moved so that its
    column stands at COLUMN, and every spoke and caster on a plane through the column axis that differs from the
    others only by its yaw, the caster's wheel drawn out along its plane (the example places each caster's plane
    at its wheel instead: origins turned about the axis)."""
    moved = program.transformed(program.load(os.path.join(EXAMPLES, "office_chair" + program.SUFFIX)),
                                translation=COLUMN + (0.0,))
    data = program.to_dict(moved)
    for part in data["parts"]:
        if part["label"] == "caster":
            ext = part["extrusions"][0]
            x, y, _ = ext["plane"]["origin"]
            ext["plane"]["origin"][:2] = list(COLUMN)
            ext["profile"]["outer"]["curves"][0]["center"] = [math.hypot(x - COLUMN[0], y - COLUMN[1]), 0.0]
    return program.from_dict(data)
