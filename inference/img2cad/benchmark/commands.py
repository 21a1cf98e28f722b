"""`img2cad evaluate` (no subcommand): the whole benchmark in one run, written to --out as
README.md, results.json and the figures. Bad inputs are one-line errors with exit 1 (2 for
bad option values), and nothing is written before every input has been checked."""

import datetime
import json
import os
import shlex
import subprocess
import sys
import time

from freecad_img2cad import program

from .. import clitools
from ..stage2 import TEMPERATURE
from . import methods

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
CONFIG_KEYS = ("structure_weights", "assembler", "ablations")


def add_arguments(p):
    p.add_argument("--data", action="append", metavar="DIR", help="a generated dataset folder (repeatable)")
    p.add_argument("--split", default="test", choices=("train", "val", "test", "all"),
                   help="objects to score (all: every object, for a dataset made only for testing)")
    p.add_argument("--styles", default="all", choices=("all", "training", "heldout"),
                   help="heldout: only the styles nothing was built from (data.dataset.HELDOUT_STYLES), the measure "
                        "of shapes beyond what training saw; training: only the others")
    p.add_argument("--fit", default="fast", choices=("fast", "full"), help="the -fit rows' fit mode")
    p.add_argument("--structure", default="predicted", choices=("predicted", "gt"),
                   help="structure for img2cad, guidance-off and the ablations: stage 1's or the ground truth")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="JSON with any of: structure_weights (path), assembler {category: stem}, "
                        "ablations {variant: {category: stem}}; paths relative to the file")
    p.add_argument("--categories", nargs="+", default=None, metavar="CATEGORY",
                   help="categories to evaluate, spaces or commas between (default: every category in --data)")
    p.add_argument("--methods", default=",".join(methods.METHODS), metavar="LIST",
                   help="comma list of rows (default: all of %s)" % ", ".join(methods.METHODS))
    p.add_argument("--train-data", action="append", default=None, metavar="DIR",
                   help="datasets whose train split feeds the retrieval and template baselines (default: --data)")
    p.add_argument("--limit", type=int, default=0, help="first N objects per category only (0: all)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=32, help="stage-2 sampling steps")
    p.add_argument("--samples", type=int, default=1, help="stage-2 samples per object (the first returned is scored)")
    p.add_argument("--temperature", type=float, default=TEMPERATURE,
                   help="stage-2 starting-noise scale (default %(default)s; 0: the noise mean)")
    p.add_argument("--views", type=int, default=2, choices=(1, 2), help="2: also run img2cad on the arbitrary view 1")
    p.add_argument("--grid", type=int, default=3, metavar="K", help="objects per category in the qualitative grid")
    p.add_argument("--workers", type=int, default=1, help="worker processes (results do not depend on it)")
    p.add_argument("--threads", type=int, default=1, help="torch threads per process")
    p.add_argument("--out", default=os.path.join("docs", "results"), metavar="DIR")


class InputError(Exception):
    """A bad input: the message names it."""


def _comma_list(text, allowed, what):
    items = [x.strip() for x in text.split(",") if x.strip()]
    unknown = [x for x in items if x not in allowed]
    if unknown or not items:
        raise InputError("unknown %s %s (expected a comma list of: %s)" % (what, ", ".join(unknown) or "(none)",
                                                                        ", ".join(allowed)))
    return tuple(x for x in allowed if x in items)


def _config(path):
    if path is None:
        return {}
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except OSError as e:
        raise InputError("%s: cannot read (%s)" % (path, e.strerror or e)) from None
    except ValueError as e:
        raise InputError("%s: not valid JSON (%s)" % (path, e)) from None
    if not isinstance(data, dict) or set(data) - set(CONFIG_KEYS):
        raise InputError("%s: expected an object with keys among %s" % (path, ", ".join(CONFIG_KEYS)))
    base = os.path.dirname(os.path.abspath(path))

    def here(p):
        if not isinstance(p, str):
            raise InputError("%s: weights paths must be strings, got %r" % (path, p))
        return os.path.join(base, p)

    out = {}
    if "structure_weights" in data:
        out["structure_weights"] = here(data["structure_weights"])
    out["assembler"] = {c: here(s) for c, s in (data.get("assembler") or {}).items()}
    out["ablations"] = {v: {c: here(s) for c, s in stems.items()} for v, stems in (data.get("ablations") or {}).items()}
    for c in list(out["assembler"]) + [c for stems in out["ablations"].values() for c in stems]:
        if c not in program.CATEGORIES:
            raise InputError("%s: unknown category %r" % (path, c))
    for v in out["ablations"]:
        if v not in methods.ABLATIONS:
            raise InputError("%s: unknown ablation %r (expected one of: %s)" % (path, v, ", ".join(methods.ABLATIONS)))
    return out


def _datasets(roots, split):
    """[(root, settings, records of the split)]."""
    from ..data import dataset

    out = []
    for root in roots:
        if not os.path.isdir(root):
            raise InputError("%s: no such dataset folder" % root)
        settings = dataset.read_json(os.path.join(root, dataset.CONFIG_FILE))
        out.append((root, settings, dataset.records(root, None if split == "all" else split)))
    return out


def _test_records(data, categories, split, limit, styles="all"):
    from ..data import dataset

    chosen = []
    for c in categories:
        records = [r for _, _, rs in data for r in rs if r.category == c and dataset.wanted_style(r, styles)]
        if not records:
            raise InputError("%s: no %s objects of category %s%s" % (", ".join(root for root, _, _ in data), split, c,
                                                                   "" if styles == "all" else " in the %s styles" % styles))
        chosen += records[:limit] if limit else records
    return chosen


def _baselines(plan, models, train_roots, categories):
    """The retrieval and template baselines of the train split, held-out styles left out (as
    the library leaves them out), so the held-out rows are unseen by every method."""
    from ..data import dataset
    from . import baselines

    train = _datasets(train_roots, "train")
    notes = {}
    for c in categories:
        records = [r for _, _, rs in train for r in rs if r.category == c and not dataset.is_heldout(r)]
        if not records:
            raise InputError("%s: no train objects of category %s for the retrieval and template baselines "
                             "(pass --train-data, or --methods without them)" % (", ".join(train_roots), c))
        if {"retrieval", "retrieval-fit"} & set(plan.methods):
            plan.retrieval[c] = baselines.Retrieval.build(records, models.embed)
        if {"template", "template-fit"} & set(plan.methods):
            plan.templates[c], notes[c] = baselines.mean_template([r.program() for r in records])
    return notes


def _load_weights(plan, models, categories):
    """Load every model the plan needs (so a bad file fails before the run); their ids."""
    ids = {}
    stage2 = [m for m in plan.methods if m in methods.ASSEMBLED]
    if (plan.structure == "predicted" and set(stage2) - {"img2cad-gt", "img2cad-gt-fit"}) or \
            {"retrieval", "retrieval-fit"} & set(plan.methods):
        ids["structure"] = models.predictor.id
    for c in categories:
        if any(m not in methods.ABLATIONS for m in stage2):
            ids["assembler-" + c] = models.assembler(c).meta["id"]
        for v in methods.ABLATIONS:
            if v in stage2 and methods.available(v, c, plan):
                ids["%s-%s" % (v, c)] = models.assembler(c, v).meta["id"]
    return ids


def _git():
    def git(*words):
        return subprocess.run(("git", "-C", REPO) + words, capture_output=True, text=True, timeout=30).stdout.strip()

    try:
        return git("rev-parse", "--short=12", "HEAD") or "unknown", bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return "unknown", False


def command_line(args):
    words = ["img2cad", "evaluate"]
    for d in args.data or ():
        words += ["--data", d]
    for d in args.train_data or ():
        words += ["--train-data", d]
    for name in ("split", "styles", "fit", "structure", "config", "categories", "methods", "limit", "seed", "steps", "samples",
                 "temperature", "views", "grid", "workers", "threads", "out"):
        value = getattr(args, name)
        if value is not None:
            words += ["--" + name.replace("_", "-"), ",".join(value) if isinstance(value, list) else str(value)]
    return " ".join(shlex.quote(w) for w in words)


def main(args):
    from ..data.dataset import DatasetError
    from ..weightfiles import WeightsError

    for name, low in (("limit", 0), ("steps", 1), ("samples", 1), ("grid", 0), ("workers", 1), ("threads", 1)):
        if getattr(args, name) < low:
            print("error: --%s must be at least %d, got %d" % (name, low, getattr(args, name)), file=sys.stderr)
            return 2
    try:
        return _run(args)
    except (InputError, DatasetError, WeightsError, ValueError, OSError) as e:
        print("error: %s" % e, file=sys.stderr)
        return 1


def _run(args):
    from . import figures, report
    from . import run as runner
    from . import summary

    started = time.perf_counter()
    if not args.data:
        raise InputError("--data DIR is required (a folder from `img2cad data generate`)")
    chosen_methods = _comma_list(args.methods, methods.METHODS, "method")
    data = _datasets(args.data, args.split)
    present = sorted({r.category for _, _, rs in data for r in rs} | {s.get("category") for _, s, _ in data} - {None},
                     key=program.CATEGORIES.index)
    categories = (_comma_list(",".join(args.categories), program.CATEGORIES, "category") if args.categories
                  else tuple(present))
    records = _test_records(data, categories, args.split, args.limit, args.styles)
    config = _config(args.config)
    if args.structure == "gt":
        chosen_methods = tuple(m for m in chosen_methods if m not in ("img2cad-gt", "img2cad-gt-fit"))  # = img2cad
    ablations = config.get("ablations") or methods.shipped_ablations(categories)
    skipped = []
    for v in (v for v in methods.ABLATIONS if v in chosen_methods):
        missing = [c for c in categories if c not in ablations.get(v, {})]
        if missing:
            where = args.config if config.get("ablations") else os.path.relpath(methods.ablation_stem(v, "<category>"))
            skipped.append("%s: no weights for %s (looked in %s)" % (v, ", ".join(missing), where))
    keep = frozenset(r.id for c in categories for r in [x for x in records if x.category == c][:args.grid])
    plan = methods.Plan(chosen_methods, args.structure, args.steps, args.samples, args.seed, args.temperature,
                        args.views, config.get("structure_weights"), config.get("assembler", {}), ablations,
                        keep_programs=keep, threads=args.threads, fit=args.fit)
    models = methods.Models(plan)
    weight_ids = _load_weights(plan, models, categories)
    train_roots = args.train_data or args.data
    baseline_rows = {"retrieval", "retrieval-fit", "template", "template-fit"}
    template_notes = _baselines(plan, models, train_roots, categories) if baseline_rows & set(chosen_methods) else {}
    if not clitools.make_output_dir(args.out):
        return 1

    results = runner.run(records, plan, workers=args.workers)
    commit, dirty = _git()
    chosen_ids = {r.id for r in records}
    result = {
        "command": command_line(args), "commit": commit, "dirty": dirty,
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "host": "%d CPUs, load %.1f at the end" % (os.cpu_count() or 0, os.getloadavg()[0]),
        "split": args.split, "styles": args.styles, "fit": args.fit, "structure": args.structure, "steps": args.steps, "samples": args.samples,
        "temperature": args.temperature, "seed": args.seed, "views": args.views, "workers": args.workers,
        "threads": args.threads,
        "categories": list(categories), "methods": list(chosen_methods), "skipped": skipped,
        "data": [{"root": root, "category": s.get("category"), "seed": s.get("seed"), "views": s.get("views"),
                  "size": s.get("size"), "objects": len(chosen_ids & {r.id for r in rs})}
                 for root, s, rs in data],
        "train_data": list(train_roots), "weights": weight_ids, "template": template_notes,
        "summary": summary.summarise(results, chosen_methods, list(categories)),
        "view_consistency": summary.view_consistency(results, list(categories)),
        "gt_sym_chamfer": summary.ground_truth_symmetry(results, list(categories)),
        "objects": [{k: v for k, v in r.items() if k != "programs"} for r in results],
    }
    result["figures"] = figures.write(results, {r.id: r for r in records}, args.out)
    result["seconds"] = time.perf_counter() - started
    report.write(result, args.out)
    print(report.main_table(result))
    print("%s: README.md, results.json, %s (%.0f s)" % (args.out, ", ".join(result["figures"]) or "no figures",
                                                      result["seconds"]))
    return 0
