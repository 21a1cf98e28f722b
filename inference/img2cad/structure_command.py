"""`img2cad structure PROGRAM…`: print the structure-only view of programs in the structure language.

With several programs each text is preceded by a `==> PATH <==` line (as `head` does).
"""

import sys

from freecad_img2cad import program, structure


def main(args):
    failed = shown = 0
    for path in args.programs:
        try:
            prog = program.load(path)
        except program.ProgramError as e:
            print("error: %s" % e, file=sys.stderr)
            failed += 1
            continue
        if len(args.programs) > 1:
            sys.stdout.write("%s==> %s <==\n" % ("\n" if shown else "", path))
        sys.stdout.write(structure.to_text(structure.structure_of(prog)))
        shown += 1
    return 1 if failed else 0
