"""Where the workbench's icons live. Init.py and InitGui.py run without __file__,
so they locate resources through this package instead."""

import os

ICON_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "icons")


def icon(name):
    """Absolute path of the icon ``name`` (``"img2cad"`` -> ``.../icons/img2cad.svg``)."""
    return os.path.join(ICON_DIR, name + ".svg")
