"""Command-line entries of stage 1: `img2cad train structure` (main), `img2cad train vlm`
(finetune) and the structure benchmark `img2cad evaluate structure` (evaluate)."""

import json
import sys

from .. import clitools


def add_train_arguments(p):
    p.add_argument("--data", required=True, action="append", metavar="DIR",
                   help="a generated dataset, or a folder of them (repeatable)")
    p.add_argument("--out", required=True, metavar="DIR", help="checkpoints and the selected weights")
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--encoder", default="cnn", choices=("cnn", "efficientnet-lite0"),
                   help="the image side: a CNN learned from scratch, or an adapter over the frozen "
                        "EfficientNet-Lite0's cached features (run `img2cad data features` on each dataset first)")
    p.add_argument("--size", type=int, default=None,
                   help="model input size in pixels (a multiple of 8; default 64; efficientnet-lite0: 224 only)")
    p.add_argument("--width", type=int, default=128, help="transformer width")
    p.add_argument("--layers", type=int, default=3, help="decoder layers")
    p.add_argument("--ffn", type=int, default=256, help="decoder feed-forward size")
    p.add_argument("--eval-every", type=int, default=500, metavar="STEPS")
    p.add_argument("--category", default="all", choices=("all", "chair", "table", "storagefurniture"))
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    p.add_argument("--cpu-seconds", type=float, default=None, metavar="S",
                   help="also stop when the training steps have used S seconds of process CPU time "
                        "(validation and loading not counted); the cosine decay follows the budget")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument("--init", default=None, metavar="WEIGHTS",
                   help="start from these .safetensors weights (same decoder; the image size may differ)")
    p.add_argument("--precision", default="auto", choices=("auto", "fp32", "bf16"),
                   help="auto: fp32 (bf16 autocast measured slower on CPUs without bf16 instructions)")


def command_line(args):
    """The full `img2cad train structure` command of these arguments, defaults spelled out."""
    return clitools.command_line(
        ["img2cad", "train", "structure"], args,
        ("data", "out", "steps", "seed", "batch", "lr", "encoder", "size", "width", "layers", "ffn", "eval_every",
         "category", "threads", "precision", "cpu_seconds", "init"), ("resume",))


def main(args):
    from .. import distributed
    from ..data import dataset
    from ..features.efficientnet import SIDE
    from . import predictor, train

    features = args.encoder == "efficientnet-lite0"
    args.size = args.size or (SIDE if features else 64)
    if features and args.size != SIDE:
        print("error: the efficientnet-lite0 encoder sees %d px images (--size %d), got %d" % (SIDE, SIDE, args.size),
              file=sys.stderr)
        return 2
    if args.cpu_seconds is not None and args.cpu_seconds <= 0:
        print("error: --cpu-seconds must be positive, got %g" % args.cpu_seconds, file=sys.stderr)
        return 2
    for name, low in (("steps", 1), ("batch", 1), ("eval_every", 1), ("threads", 1), ("size", 32), ("width", 8), ("layers", 1), ("ffn", 8)):
        if getattr(args, name) < low:
            print("error: --%s must be at least %d" % (name.replace("_", "-"), low), file=sys.stderr)
            return 2
    if args.width % 4:
        print("error: --width must be a multiple of 4 (the attention heads), got %d" % args.width, file=sys.stderr)
        return 2
    if args.size % 8:
        print("error: --size must be a multiple of 8, got %d" % args.size, file=sys.stderr)
        return 2
    if not clitools.make_output_dir(args.out):
        return 1
    with distributed.init(cuda=False) as context:
        if args.batch < context.world:
            print("error: --batch (%d) must be at least the number of processes (%d)" % (args.batch, context.world),
                  file=sys.stderr)
            return 2
        try:
            train.train(args.data, args.out, context, steps=args.steps, seed=args.seed, batch=args.batch, lr=args.lr,
                        resume=args.resume, size=args.size, eval_every=args.eval_every, category=args.category,
                        threads=args.threads, command=command_line(args), init=args.init, precision=args.precision,
                        cpu_seconds=args.cpu_seconds,
                        model_options={"width": args.width, "layers": args.layers, "ffn": args.ffn,
                                       "encoder": args.encoder})
        except (dataset.DatasetError, predictor.WeightsError, OSError) as e:
            print("error: %s" % e, file=sys.stderr)
            return 1
    return 0


def add_finetune_arguments(p):
    p.add_argument("--model", required=True, metavar="DIR", help="local Qwen2-VL or Mllama folder (no download)")
    p.add_argument("--data", required=True, action="append", metavar="DIR",
                   help="a generated dataset, or a folder of them (repeatable); the train split is used")
    p.add_argument("--out", required=True, metavar="DIR", help="where the LoRA adapter is written")
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--lr", type=float, default=2e-4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--views", type=int, default=None, help="views per object (default: all)")


def finetune(args):
    """`img2cad train vlm`: a LoRA adapter for a local VLM, loss on the answer only."""
    from ..data import dataset
    from . import train, vlm

    if args.steps < 1:
        print("error: --steps must be at least 1", file=sys.stderr)
        return 2
    try:
        records = [r for root in train.dataset_roots(args.data) for r in dataset.records(root, "train")]
        if not clitools.make_output_dir(args.out):
            return 1
        vlm.finetune(args.model, records, args.out, steps=args.steps, lr=args.lr, seed=args.seed, views=args.views,
                     log=lambda line: print(line, file=sys.stderr, flush=True))
    except (dataset.DatasetError, vlm.VLMError, OSError) as e:
        print("error: %s" % e, file=sys.stderr)
        return 1
    print("adapter written to %s" % args.out)
    return 0


def evaluate(args):
    """Structure metrics of a predictor on a split of generated datasets, as JSON."""
    import time

    import torch

    from ..data import dataset, visibility
    from . import metrics, predictor, train

    torch.set_num_threads(args.threads)
    try:
        pred = predictor.load_predictor("builtin", args.weights)
        vocab = pred.vocab
        examples = train.load_examples(train.dataset_roots(args.data), args.split, vocab, dataset.Record.image,
                                       styles=args.styles)
    except (dataset.DatasetError, predictor.WeightsError, OSError) as e:
        print("error: %s" % e, file=sys.stderr)
        return 1
    truths = [vocab.decode(ids) for ids in examples.ids]
    asked = [c if args.category == "given" else "auto" for c in examples.categories]
    found, start = [], time.perf_counter()
    for i in range(0, len(truths), args.batch):
        found += pred.predict_batch(examples.inputs[i:i + args.batch], asked[i:i + args.batch])
    batch_seconds = (time.perf_counter() - start) / len(truths)
    report = {"split": args.split, "styles": args.styles, "category_mode": args.category, "weights": pred.path,
              "batched_seconds_per_image": round(batch_seconds, 4), "groups": {}, "observable": {}}
    # the objects whose every part the view shows: what the image alone can determine
    hidden = [visibility.hidden_parts(rec, view) for rec, view in examples.records]
    for cat in sorted(set(examples.categories)) + ["all"]:
        for view in ("frontal", "arbitrary"):
            idx = [i for i, (c, v) in enumerate(zip(examples.categories, examples.views))
                   if cat in ("all", c) and v == view]
            if not idx:
                continue
            group = "%s/%s" % (cat, view)
            report["groups"][group] = metrics.structure_metrics([found[i].structure for i in idx],
                                                                [truths[i] for i in idx])
            known = [i for i in idx if hidden[i] is not None]
            seen = [i for i in known if not hidden[i]]
            if known:
                report["observable"][group] = dict(
                    metrics.structure_metrics([found[i].structure for i in seen], [truths[i] for i in seen]) if seen
                    else {"n": 0}, share=round(len(seen) / len(known), 4))
    if args.timing:
        timed = [examples.inputs[i] for i in range(0, len(truths), max(1, len(truths) // args.timing))][:args.timing]
        def image_side(image):  # the model's input: pixels, or the frozen encoder's maps
            return pred.tensor([image])

        for key, work in (("single_image", pred.predict), ("image_side", image_side)):
            report[key + "_median_seconds"] = metrics.median_seconds(work, timed)
            report[key + "_median_cpu_seconds"] = metrics.median_seconds(work, timed, time.process_time)
    text = json.dumps(report, indent=1)
    if args.out:
        from freecad_img2cad import files

        files.write_text(args.out, text + "\n")
    print(text)
    return 0


def add_evaluate_parser(sub):
    """`img2cad evaluate structure`."""
    e = sub.add_parser("structure", help="structure metrics of stage 1 per category and view kind")
    e.add_argument("--data", required=True, action="append", metavar="DIR")
    e.add_argument("--weights", default=None, help="default: the shipped weights")
    e.add_argument("--split", default="test", choices=("train", "val", "test"))
    e.add_argument("--styles", default="all", choices=("all", "training", "heldout"),
                   help="heldout: only the styles training never sees (data.dataset.HELDOUT_STYLES); "
                        "training: the others")
    e.add_argument("--category", default="auto", choices=("auto", "given"),
                   help="predict the category from the image, or give the true one")
    e.add_argument("--batch", type=int, default=64)
    e.add_argument("--threads", type=int, default=2)
    e.add_argument("--timing", type=int, default=0, metavar="N", help="also time N single-image predictions")
    e.add_argument("--out", default=None, metavar="FILE", help="also write the JSON report here")
    e.set_defaults(run=evaluate)

