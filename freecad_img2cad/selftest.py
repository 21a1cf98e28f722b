"""`freecadcmd -t freecad_img2cad.selftest` (and the Test workbench) run every FreeCAD-side test.

Init.py lists this module in FreeCAD.__unit_test__; unittest calls load_tests, which
discovers tests/freecad/test_img2cad_*.py with tests/freecad as the top-level folder, so the
test files import each other by plain name and nothing called `tests` is ever imported.
"""

import os

import freecad_img2cad

TEST_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(freecad_img2cad.__file__))),
                        "tests", "freecad")
PATTERN = "test_img2cad_*.py"


def load_tests(loader, standard_tests, pattern):
    return loader.discover(TEST_DIR, pattern=PATTERN, top_level_dir=TEST_DIR)
