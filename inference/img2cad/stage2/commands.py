"""`img2cad train assembler` and `img2cad evaluate assembler`: argument checks, one-line errors."""

import os
import sys

from .. import clitools
from . import OUTPUTS, TEMPERATURE, VARIANTS


def _error(message):
    print("error: %s" % message, file=sys.stderr)
    return 1


def train_main(args):
    from .. import distributed
    from ..data.dataset import DatasetError
    from . import train

    if not os.path.isdir(args.data):
        return _error("%s: no such dataset folder" % args.data)
    if not clitools.make_output_dir(args.out):
        return 1
    cfg = train.TrainConfig(
        data=args.data, category=args.category, out=args.out, steps=args.steps, seed=args.seed, batch=args.batch,
        lr=args.lr, variant=args.variant, row_depth=args.row_depth, global_depth=args.global_depth,
        part_code_in_rows=args.part_code_in_rows, x0_weight=args.x0_weight,
        output=args.output, init=args.init or "", val_every=args.val_every, image_encoder=args.image_encoder,
        image_folder=args.image_folder or "", precision=args.precision, resume=args.resume, threads=args.threads,
        cpu_seconds=args.cpu_seconds, command=clitools.command_line(
            ["img2cad", "train", "assembler"], args,
            ("data", "category", "out", "steps", "seed", "batch", "lr", "variant", "row_depth", "global_depth",
             "x0_weight", "output", "init", "val_every", "image_encoder", "image_folder", "precision", "threads",
             "cpu_seconds"), ("part_code_in_rows", "resume")))
    with distributed.init() as context:
        try:
            best = train.train(cfg, context)
        except (DatasetError, ValueError, OSError) as e:
            return _error(str(e))
    if context.is_main:
        print("%s: best val loss %.4f" % (os.path.join(args.out, train.BEST_STEM), best))
    return 0


def evaluate_main(args):
    from ..data.dataset import DatasetError
    from . import evaluate, weights

    if not os.path.isdir(args.data):
        return _error("%s: no such dataset folder" % args.data)
    try:
        report = evaluate.run(args.data, args.category, args.weights, args.split, args.limit, args.samples,
                              args.steps, args.guidance, args.seed, args.temperature, args.styles)
    except (DatasetError, weights.WeightsError, ValueError, OSError) as e:
        return _error(str(e))
    text = evaluate.format_report(report)
    print(text)
    if args.out:
        evaluate.save_report(report, args.out)
    return 0


def add_train_parser(train_sub):
    """The `assembler` subcommand of `img2cad train`."""
    a = train_sub.add_parser("assembler", help="stage 2: train the TrAssembler on a generated dataset")
    a.add_argument("--data", required=True, metavar="DIR", help="a dataset from `img2cad data generate`")
    a.add_argument("--category", required=True, choices=("chair", "table", "storagefurniture"))
    a.add_argument("--out", required=True, metavar="DIR", help="checkpoints, train.log and the best weights")
    a.add_argument("--steps", type=int, default=2000)
    a.add_argument("--seed", type=int, default=0)
    a.add_argument("--batch", type=int, default=8)
    a.add_argument("--lr", type=float, default=3e-4)
    a.add_argument("--variant", default="full", choices=VARIANTS,
                   help="full, a paper ablation, or a regression head that starts one (--init)")
    a.add_argument("--row-depth", type=int, default=2, metavar="N", help="blocks of the row transformer")
    a.add_argument("--global-depth", type=int, default=2, metavar="N",
                   help="blocks of the global transformer over parts (flat: added to --row-depth)")
    a.add_argument("--part-code-in-rows", action="store_true",
                   help="hierarchical variants: add each part's code (instance and label) to its rows before "
                        "the row transformer, not only at the global stage")
    a.add_argument("--x0-weight", type=float, default=1.0, metavar="W",
                   help="flow variants: weight of the x0 squared-error term beside the GM-NLL (0: NLL only)")
    a.add_argument("--output", choices=OUTPUTS, default=OUTPUTS[0],
                   help="flow variants: the head's values as preconditioned x0 means or as velocity means "
                        "(the first shipped weights)")
    a.add_argument("--init", metavar="WEIGHTS",
                   help="start from trained weights of the same shape (regression weights may start a "
                        "preconditioned flow model)")
    a.add_argument("--val-every", type=int, default=200, metavar="N", help="validate (val split) every N steps")
    a.add_argument("--image-encoder", default="cnn", choices=("cnn", "dinov2", "efficientnet-lite0"),
                   help="cnn: learned from scratch on 128 px; dinov2: frozen, from --image-folder; "
                        "efficientnet-lite0: an adapter over the frozen encoder's cached maps "
                        "(run `img2cad data features --data DIR` first)")
    a.add_argument("--image-folder", default=None, metavar="DIR", help="dinov2: local transformers folder")
    a.add_argument("--precision", default="auto", choices=("auto", "fp32", "bf16"))
    a.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    a.add_argument("--cpu-seconds", type=float, default=None, metavar="S",
                   help="also stop when the training steps have used S seconds of process CPU time "
                        "(validation and loading not counted); the cosine decay follows the budget")
    a.add_argument("--resume", action="store_true", help="continue from DIR/last.pt")
    a.set_defaults(run=train_main)


def add_evaluate_parser(evaluate_sub):
    """The `assembler` subcommand of `img2cad evaluate`."""
    e = evaluate_sub.add_parser("assembler", help="stage 2 with ground-truth structure: CD, OCC, #SCC, SymChamfer")
    e.add_argument("--data", required=True, metavar="DIR")
    e.add_argument("--category", required=True, choices=("chair", "table", "storagefurniture"))
    e.add_argument("--weights", default=None, metavar="STEM", help="weights (default: the shipped ones)")
    e.add_argument("--split", default="test", choices=("val", "test"))
    e.add_argument("--styles", default="all", choices=("all", "training", "heldout"),
                   help="heldout: only the styles training never sees (data.dataset.HELDOUT_STYLES); "
                        "training: the others")
    e.add_argument("--limit", type=int, default=0, help="first N objects only (0: all)")
    e.add_argument("--samples", type=int, default=1, help="samples per object (the first valid one is scored)")
    e.add_argument("--steps", type=int, default=32)
    e.add_argument("--guidance", choices=("on", "off"), default="on")
    e.add_argument("--temperature", type=float, default=TEMPERATURE,
                   help="starting-noise scale of the sampler (default %(default)s; 0: the noise mean)")
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--out", default=None, metavar="JSON", help="also write the report here")
    e.set_defaults(run=evaluate_main)
