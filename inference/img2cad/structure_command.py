"""`img2cad structure PROGRAM…`: print the structure-only view of programs in the structure language.

With several programs each text is preceded by a `==> PATH <==` line (as `head` does).
"""

import sys

from freecad_img2cad import structure

from .clitools import load_programs


def main(args):
    loaded = load_programs(args.programs)
    for shown, (path, prog) in enumerate(loaded):
        if len(args.programs) > 1:
            sys.stdout.write("%s==> %s <==\n" % ("\n" if shown else "", path))
        sys.stdout.write(structure.to_text(structure.structure_of(prog)))
    return 0 if len(loaded) == len(args.programs) else 1
