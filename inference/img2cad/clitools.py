"""What every `img2cad` subcommand does the same way: report bad inputs in one line on
stderr and create the output folder."""

import os
import sys

from freecad_img2cad import program


def load_programs(paths):
    """[(path, Program)] of the inputs that load; one `error:` line per one that does not."""
    loaded = []
    for path in paths:
        try:
            loaded.append((path, program.load(path)))  # its errors start with the file name
        except program.ProgramError as e:
            print("error: %s" % e, file=sys.stderr)
    return loaded


def make_output_dir(path):
    """Create the output folder; False (and a one-line error) when that is impossible."""
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as e:
        print("error: %s: cannot create the output folder (%s)" % (path, e.strerror or e), file=sys.stderr)
        return False
    return True
