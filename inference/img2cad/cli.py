"""`img2cad` command line. Each subcommand lives in its own module, imported lazily
so `img2cad validate` does not pay for importing CadQuery or torch.

Every command exits non-zero with one line per failed input on stderr and writes
nothing partial, also when stopped: SIGTERM and SIGHUP are raised as Terminated, like
Ctrl-C's KeyboardInterrupt, so every `finally` runs (children killed, staging folders removed).
"""

import argparse
import signal
import sys


class Terminated(KeyboardInterrupt):
    """The command was asked to stop by a signal other than Ctrl-C."""

    def __init__(self, signum):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _raise_terminated(signum, frame):
    raise Terminated(signum)


def _validate(args):
    from .clitools import load_programs

    loaded = load_programs(args.programs)
    for path, prog in loaded:
        print("%s: ok (%s, %d parts)" % (path, prog.category, len(prog.parts)))
    return 0 if len(loaded) == len(args.programs) else 1


def _build(args):
    from . import builds

    return builds.main(args)


def _fcstd(args):
    from . import freecad_runner

    return freecad_runner.main(args)


def _structure(args):
    from . import structure_command

    return structure_command.main(args)


def _deepcad(args):
    from . import deepcad_h5

    return deepcad_h5.main(args)


def _data(args):
    from .data import commands

    return commands.main(args)


def _features(args):
    from .features import commands

    return commands.main(args)


def parser():
    p = argparse.ArgumentParser(prog="img2cad", description="Img2CAD: one photo of furniture to an editable CAD program.")
    sub = p.add_subparsers(dest="command", required=True)

    v = sub.add_parser("validate", help="check program files and report the first defect of each")
    v.add_argument("programs", nargs="+", metavar="PROGRAM")
    v.set_defaults(run=_validate)

    b = sub.add_parser("build", help="program -> DIR/<stem>.stl and DIR/<stem>.step via CadQuery")
    b.add_argument("programs", nargs="+", metavar="PROGRAM")
    b.add_argument("--out", required=True, metavar="DIR")
    b.add_argument("--formats", default="stl,step", help="comma list of stl, step, obj, glb, png (default: stl,step)")
    b.add_argument("--timeout", type=float, default=60.0, help="seconds per program before the build is killed")
    b.set_defaults(run=_build)

    f = sub.add_parser("fcstd", help="program -> DIR/<stem>.FCStd (+ .step) built by FreeCADCmd as a PartDesign tree")
    f.add_argument("programs", nargs="+", metavar="PROGRAM")
    f.add_argument("--out", required=True, metavar="DIR")
    f.add_argument("--freecadcmd", default=None, help="FreeCADCmd executable (default: freecadcmd on PATH)")
    f.add_argument("--timeout", type=float, default=300.0, help="seconds for the whole FreeCADCmd run")
    f.set_defaults(run=_fcstd)

    s = sub.add_parser("structure", help="print the structure-only view of programs in the structure language")
    s.add_argument("programs", nargs="+", metavar="PROGRAM")
    s.set_defaults(run=_structure)

    d = sub.add_parser("deepcad", help="convert between programs and the official Img2CAD/DeepCAD cad.h5 layout")
    dsub = d.add_subparsers(dest="direction", required=True)
    di = dsub.add_parser("import", help="cad.h5 -> DIR/<name>.img2cad.json")
    di.add_argument("h5", nargs="+", metavar="CAD_H5")
    di.add_argument("--category", required=True, choices=("chair", "table", "storagefurniture"))
    di.add_argument("--size", type=float, default=None, metavar="MM", help="real size of the largest side (default: the size recorded by img2cad export, else per category)")
    di.add_argument("--out", required=True, metavar="DIR")
    de = dsub.add_parser("export", help="program -> DIR/<stem>/cad.h5")
    de.add_argument("programs", nargs="+", metavar="PROGRAM")
    de.add_argument("--out", required=True, metavar="DIR")
    d.set_defaults(run=_deepcad)

    g = sub.add_parser("data", help="procedural CAD-ified furniture: programs, meshes, renders")
    gsub = g.add_subparsers(dest="action", required=True)
    gen = gsub.add_parser("generate", help="generate a dataset (deterministic for a seed, resumable)")
    gen.add_argument("--category", required=True, choices=("chair", "table", "storagefurniture"))
    gen.add_argument("-n", type=int, required=True, metavar="N", help="number of objects")
    gen.add_argument("--out", required=True, metavar="DIR")
    gen.add_argument("--seed", type=int, default=0)
    gen.add_argument("--workers", type=int, default=1)
    gen.add_argument("--views", type=int, default=2, help="renders per object: the frontal view plus N-1 arbitrary views")
    gen.add_argument("--cluttered", type=int, default=0, metavar="K",
                     help="the last K views get a photo-like busy background (a room or clutter); the others any "
                          "background, a busy one half of the time (default: 0)")
    gen.add_argument("--size", type=int, default=512, help="render size in pixels")
    gen.add_argument("--mix", choices=("default", "home"), default="default",
                     help="style weights: default (what every seed made so far was drawn with) or home (weighted "
                          "towards what homes and offices have most)")
    gen.add_argument("--styles", choices=("all", "training"), default="all",
                     help="training: never a held-out style (data.dataset.HELDOUT_STYLES), for training data")
    gen.add_argument("--shard", default=None, metavar="I/N",
                     help="make only the samples with index %% N == I-1 (1 <= I <= N): the N shards together make "
                          "the dataset of one run without --shard; they may share one --out and run at once")
    gen.add_argument("--ray", default=None, metavar="ADDRESS",
                     help="run the samples as tasks on the Ray cluster at ADDRESS (what `ray start --head` prints) "
                          "instead of --workers local processes")
    feat = gsub.add_parser("features", help="cache the frozen image encoder's features beside every view of a "
                                            "dataset (resumable; recomputed when the encoder's weights change)")
    feat.add_argument("--data", required=True, metavar="DIR", help="a folder made by `img2cad data generate`")
    feat.add_argument("--workers", type=int, default=1, help="CPU threads for the encoder")
    feat.add_argument("--ray", default=None, metavar="ADDRESS",
                      help="encode the views as tasks on the Ray cluster at ADDRESS (the images are read and the "
                           "caches written here)")
    feat.set_defaults(run=_features)
    g.set_defaults(run=_data)

    from . import library

    library.add_parser(sub)

    # The model stages and the server own their options; their modules import only argparse here.
    from .server import cli_parsers as server_parsers
    from .stage1 import commands as stage1_commands
    from .stage2 import commands as stage2_commands

    t = sub.add_parser("train", help="train the models")
    train_sub = t.add_subparsers(dest="model", required=True)
    ts = train_sub.add_parser("structure", help="train the built-in structure predictor (stage 1) on generated data")
    stage1_commands.add_train_arguments(ts)
    ts.set_defaults(run=stage1_commands.main)
    tv = train_sub.add_parser("vlm", help="fine-tune a LoRA adapter for a local Qwen2-VL / Mllama model on generated data")
    stage1_commands.add_finetune_arguments(tv)
    tv.set_defaults(run=stage1_commands.finetune)
    stage2_commands.add_train_parser(train_sub)
    from .features import mask_commands

    mask_commands.add_train_parser(train_sub)

    from .benchmark import commands as benchmark_commands

    ev = sub.add_parser("evaluate", help="the benchmark: every method, baseline and ablation on a dataset's test "
                                         "split, written to docs/results/ (subcommands: one stage alone)")
    benchmark_commands.add_arguments(ev)
    ev.set_defaults(run=benchmark_commands.main)
    evaluate_sub = ev.add_subparsers(dest="model", required=False, metavar="{structure,assembler}")
    stage1_commands.add_evaluate_parser(evaluate_sub)
    stage2_commands.add_evaluate_parser(evaluate_sub)

    server_parsers.add_parsers(sub)
    return p


def main(argv=None):
    args = parser().parse_args(argv)
    for signum in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, _raise_terminated)
    try:
        code = args.run(args)
    except Terminated as e:
        print("error: stopped by %s" % e, file=sys.stderr)
        code = 128 + e.signum
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        code = 130
    sys.exit(code)


if __name__ == "__main__":
    main()
