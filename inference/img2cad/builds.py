"""`img2cad build PROGRAM... --out DIR [--formats stl,step,obj,glb,png] [--timeout S]`.

Each program is built by CadQuery in a sandboxed child and written as
DIR/<stem>.<format>. A failed input prints one `error:` line on stderr and
leaves nothing behind; the others still build. Exit status 1 if any failed.
"""

import math
import os
import sys

from freecad_img2cad import program

from . import sandbox
from .clitools import make_output_dir


def main(args):
    formats = list(dict.fromkeys(f.strip().lower() for f in args.formats.split(",") if f.strip()))
    try:
        sandbox.check_formats(formats)
    except sandbox.BuildError as e:
        print("error: --%s" % e, file=sys.stderr)
        return 2
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        print("error: --timeout: must be a positive number of seconds, got %g" % args.timeout, file=sys.stderr)
        return 2
    if not make_output_dir(args.out):
        return 1
    failed, stems = 0, {}
    with sandbox.Worker() as worker:
        for path in args.programs:
            if not _build_one(worker, path, formats, args, stems):
                failed += 1
    return 1 if failed else 0


def _build_one(worker, path, formats, args, stems):
    """Build one input and print its summary or its error; True on success."""
    stem = program.stem(path)
    if stem in stems:
        print("error: %s: same output name %r as %s" % (path, stem, stems[stem]), file=sys.stderr)
        return False
    stems[stem] = path
    try:
        prog = program.load(path)  # its errors already start with the file name
    except program.ProgramError as e:
        print("error: %s" % e, file=sys.stderr)
        return False
    try:
        summary = worker.build_files(prog, formats, args.out, stem, args.timeout)
    except (program.ProgramError, OSError) as e:
        print("error: %s: %s" % (path, e), file=sys.stderr)
        return False
    for warning in summary["warnings"]:
        print("warning: %s: %s" % (path, warning), file=sys.stderr)
    print("%s: %d parts, %d solid%s, volume %.0f mm^3, %s -> %s" % (
        path, summary["parts"], summary["solids"], "" if summary["solids"] == 1 else "s", summary["volume"],
        "watertight mesh" if summary["watertight"] else "mesh NOT watertight",
        ", ".join(os.path.join(args.out, name) for name in summary["files"])))
    return True
