"""Training the built-in structure model on generated datasets.

Every view of every train-split object is one example (view 0 is frontal, the others
arbitrary), except the held-out styles (data.dataset.HELDOUT_STYLES), which neither training
nor the val selection sees, so that the benchmark's held-out split stays unseen. The image
side is the encoder kind's (stage1/inputs.py): pixels for the cnn, cached frozen-encoder maps
for efficientnet-lite0. Teacher-forced cross-entropy over the structure tokens, AdamW with
warm-up and cosine decay, light photometric and shift augmentation of pixels. `cpu_seconds`
(cpu_budget.py) stops a run when its training steps have used that much process CPU time
(validation and data loading not counted; other jobs on the machine do not change it), and the
cosine decay then follows the budget spent, so arms of an A/B get equal compute. Precision "auto" is fp32: on
this project's CPUs (no bf16 instructions) bf16 autocast made a step 1.6-1.9x slower
(docs/benchmarks.md). `init` starts from trained weights (the image position grid resized
when the image size changes), so a model can be carried to larger images or new data.
Every `eval_every` steps the model decodes (greedy, grammar-constrained) a fixed subset
of the val split; the weights with the lowest val token loss are kept as
`structure-builtin.safetensors` in the output folder (the exact-match rate is logged and
recorded, but at the low rates a small model reaches it is too noisy to select on), and
`checkpoint.pt` holds everything `--resume` needs to continue the same run.
Under torchrun (img2cad.distributed) every rank draws the same global batch of `batch` examples
and the same augmentation, and trains on its share; rank 0 validates and writes the files.
Training runs on CPU, so its processes use gloo even on a GPU box.
"""

import math
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

from freecad_img2cad import structure

from ..cpu_budget import CpuBudget
from ..data import dataset
from . import inputs, predictor, tokens

CHECKPOINT = "checkpoint.pt"
WEIGHTS = "structure-builtin.safetensors"
WARMUP = 300
PRECISIONS = ("auto", "fp32", "bf16")
VAL_EXAMPLES = 120


@dataclass(frozen=True)
class Examples:
    inputs: list  # per example what `read_view` gave: the image side (inputs.py) or the image itself
    ids: list  # token ids per example
    categories: list
    views: list  # "frontal" or "arbitrary"
    records: list  # (dataset Record, view number) per example


def dataset_roots(paths):
    """Each path is a dataset (has a manifest) or a folder of datasets."""
    roots = []
    for path in paths:
        if os.path.isfile(os.path.join(path, dataset.MANIFEST_FILE)):
            roots.append(path)
            continue
        inner = sorted(os.path.join(path, d) for d in os.listdir(path)
                       if os.path.isfile(os.path.join(path, d, dataset.MANIFEST_FILE))) if os.path.isdir(path) else []
        if not inner:
            raise dataset.DatasetError(path, "no %s here or in its sub-folders (generate one with "
                                             "`img2cad data generate`)" % dataset.MANIFEST_FILE)
        roots.extend(inner)
    return roots


def load_examples(roots, split, vocab, read_view, category="all", views=None, styles="all"):
    """Examples of one split, `read_view(record, view)` giving each one's input; `views` limits
    the views per object (None: all); `styles`: all, training (no held-out style) or heldout."""
    items, ids, categories, kinds, names = [], [], [], [], []
    for root in roots:
        for rec in dataset.records(root, split):
            if category != "all" and rec.category != category or not dataset.wanted_style(rec, styles):
                continue
            try:
                target = vocab.encode(structure.parse(rec.structure()))
            except (ValueError, OSError) as e:
                raise dataset.DatasetError(rec.structure_path, "unusable structure (%s)" % e) from None
            for k in range(len(rec.images) if views is None else min(views, len(rec.images))):
                items.append(read_view(rec, k))
                ids.append(target)
                categories.append(rec.category)
                kinds.append("frontal" if k == 0 else "arbitrary")
                names.append((rec, k))
    if not items:
        raise dataset.DatasetError(", ".join(roots), "no %s examples%s" % (
            split, "" if styles == "all" else " in the %s styles" % styles))
    return Examples(items, ids, categories, kinds, names)


def pad_batch(seqs, pad):
    import torch

    longest = max(len(s) for s in seqs)
    out = torch.full((len(seqs), longest), pad, dtype=torch.long)
    for i, s in enumerate(seqs):
        out[i, :len(s)] = torch.tensor(s)
    return out


def learning_rate(step, steps, peak, budget_spent=0.0):
    """Linear warm-up, then cosine decay to 5 % at `steps` or when the share `budget_spent` of
    a CPU budget is used up, whichever comes first."""
    if step < WARMUP:
        return peak * (step + 1) / WARMUP
    t = max((step - WARMUP) / max(1, steps - WARMUP), budget_spent)
    return peak * (0.05 + 0.95 * 0.5 * (1.0 + math.cos(math.pi * min(1.0, t))))


def _autocast(precision):
    import torch

    if precision not in PRECISIONS:
        raise ValueError("precision must be one of %s, not %r" % (", ".join(PRECISIONS), precision))
    return torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16")


def initial_weights(model, path, log):
    """Load `path`'s weights into `model`; returns their record for the training history.
    The decoder must match; the image position grid is resized bilinearly to this size."""
    import torch
    import torch.nn.functional as F

    from .model import ModelConfig

    source, config, _, _ = predictor.load_model(path)
    mine, theirs = model.cfg.to_dict(), ModelConfig(**config["model"]).to_dict()
    differs = [k for k in mine if k != "image_size" and mine[k] != theirs[k]]
    if differs:
        raise predictor.WeightsError(path, "cannot start from these weights: their model differs (%s)" % ", ".join(
            "%s %s there, %s here" % (k, theirs.get(k), mine[k]) for k in differs))
    state = source.state_dict()
    grid, old = mine["image_size"] // 8, theirs["image_size"] // 8
    if grid != old:
        position = state["encoder.position"].reshape(1, old, old, -1).permute(0, 3, 1, 2)
        position = F.interpolate(position, size=(grid, grid), mode="bilinear", align_corners=False)
        state["encoder.position"] = position.permute(0, 2, 3, 1).reshape(1, grid * grid, -1)
        log("init: image position grid %dx%d -> %dx%d" % (old, old, grid, grid))
    with torch.no_grad():
        model.load_state_dict(state)
    training = config.get("training", {})
    return {"path": path, "config_hash": config["config_hash"], "image_size": theirs["image_size"],
            "history": training.get("history", []), "selected": training.get("selected")}


def loss_of(model, images, seqs, pad):
    import torch.nn.functional as F

    batch = pad_batch(seqs, pad)
    logits = model(images, batch[:, :-1])
    return F.cross_entropy(logits.float().reshape(-1, logits.shape[-1]), batch[:, 1:].reshape(-1), ignore_index=pad)


def validate(model, vocab, limits, val, side, batch=64, precision="auto"):
    """(exact-match rate, mean token loss) on the val examples (their inputs `side`'s); the model
    is left in train mode."""
    import torch

    model.eval()
    exact, losses = 0, []
    with torch.no_grad():
        for i in range(0, len(val.ids), batch):
            x = side.batch(val.inputs[i:i + batch])
            seqs = val.ids[i:i + batch]
            with _autocast(precision):
                losses.append(float(loss_of(model, x, seqs, vocab.id(tokens.PAD))))
            found = predictor.greedy(model, vocab, x, [None] * len(seqs), limits)
            exact += sum(vocab.decode(ids) == vocab.decode(target) for (ids, _), target in zip(found, seqs))
    model.train()
    return exact / len(val.ids), float(np.mean(losses))


def val_subset(val, count, seed):
    """A fixed, view-balanced subset of the val examples (selection must not wobble between evals)."""
    rng = np.random.default_rng(seed)
    chosen = []
    for kind in ("frontal", "arbitrary"):
        idx = [i for i, v in enumerate(val.views) if v == kind]
        chosen += list(rng.permutation(idx)[:count // 2])
    chosen.sort()
    return Examples([val.inputs[i] for i in chosen], [val.ids[i] for i in chosen], [val.categories[i] for i in chosen],
                    [val.views[i] for i in chosen], [val.records[i] for i in chosen])


def train(data, out, context, steps=6000, seed=0, batch=32, lr=1e-3, resume=False, size=64, eval_every=500,
          category="all", threads=1, model_options=None, command=None, log=None, init=None, precision="auto",
          cpu_seconds=None):
    """Train, select on val and write OUT/structure-builtin.{safetensors,json}; returns the best record
    (rank 0's: the other ranks do not validate). `context`: the process group (distributed.init).
    `cpu_seconds`: also stop when the training steps have used this much CPU time (the ranks' mean)."""
    import torch

    from ..features.efficientnet import WEIGHTS_ID
    from .model import ModelConfig, StructureModel, parameter_count

    log = context.main_only(log or (lambda line: print(line, file=sys.stderr, flush=True)))
    torch.set_num_threads(threads)
    os.makedirs(out, exist_ok=True)
    vocab, limits = tokens.Vocabulary(), tokens.Limits()
    cfg = ModelConfig(vocab_size=len(vocab), image_size=size, max_len=limits.max_len, **(model_options or {}))
    side = inputs.for_config(cfg)
    roots = dataset_roots(data)
    t0, cpu0 = time.monotonic(), time.process_time()
    train_set = load_examples(roots, "train", vocab, side.of_view, category, styles="training")
    val = val_subset(load_examples(roots, "val", vocab, side.of_view, category, styles="training"), VAL_EXAMPLES, seed)
    log("data: %d train examples, %d val examples from %s, held-out styles left out (%.0f s, %.0f CPU s)"
        % (len(train_set.ids), len(val.ids), ", ".join(roots), time.monotonic() - t0, time.process_time() - cpu0))
    torch.manual_seed(seed)
    model = StructureModel(cfg)
    _autocast(precision)  # checks the name before any work
    optimizer = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=0.01)
    generator = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    record = {"step": 0, "val_exact": -1.0, "val_loss": float("inf")}
    step, history, spent = 0, [], 0.0  # history: the commands (and data) of each stretch of a resumed run
    ckpt_path = os.path.join(out, CHECKPOINT)
    if resume and os.path.exists(ckpt_path):
        state = torch.load(ckpt_path, weights_only=False)
        if ModelConfig(**state["model_config"]).to_dict() != cfg.to_dict():
            raise predictor.WeightsError(ckpt_path, "checkpoint was made with another model config: %s"
                                         % state["model_config"])
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        generator.set_state(state["generator"])
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        step, record, history = state["step"], state["best"], state["history"]
        spent = state.get("cpu_seconds", 0.0)
        log("resumed from %s at step %d" % (ckpt_path, step))
    elif init:
        started_from = initial_weights(model, init, log)
        log("init: weights of %s (config %s)" % (init, started_from["config_hash"]))
    context.seed_own_stream(seed, step)
    net = context.wrap(model)
    if context.world > 1:
        log(context.describe())
    log("model: %d parameters, %s encoder, image %d px" % (parameter_count(model), cfg.encoder, size))
    config = predictor.model_config(cfg, vocab, limits)
    history.append({"from_step": step, "command": command, "data": [_data_settings(r) for r in roots],
                    "world_size": context.world})
    if init and step == 0:
        history[-1]["init"] = started_from
    config["training"] = {"history": history, "seed": seed, "steps": steps, "batch": batch, "lr": lr,
                          "category": category, "cpu_seconds": cpu_seconds,
                          "heldout_styles_excluded": {c: list(s) for c, s in dataset.HELDOUT_STYLES.items()}}
    if cfg.encoder != "cnn":
        config["training"]["feature_weights_id"] = WEIGHTS_ID
    pad = vocab.id(tokens.PAD)
    model.train()
    order, cursor = rng.permutation(len(train_set.ids)), 0
    tick, running = time.monotonic(), []
    budget = CpuBudget(cpu_seconds, context, spent)
    while step < steps and not budget.exhausted:
        with budget.step():
            if cursor + batch > len(order):
                order, cursor = rng.permutation(len(train_set.ids)), 0
            idx = order[cursor:cursor + batch]
            cursor += batch
            x = context.share(side.batch([train_set.inputs[i] for i in idx], generator))
            for group in optimizer.param_groups:
                group["lr"] = learning_rate(step, steps, lr, budget.fraction)
            with _autocast(precision):
                loss = loss_of(net, x, [train_set.ids[i] for i in context.share(idx)], pad)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            optimizer.step()
            running.append(float(loss.detach()))
            step += 1
        last = step == steps or budget.exhausted
        if step % 50 == 0 or last:
            rate = len(running) / (time.monotonic() - tick)
            mean_loss = context.all_reduce_mean(np.mean(running))  # every rank: a collective
            log("step %d/%d  loss %.4f  lr %.2e  %.2f steps/s  %s%s"
                % (step, steps, mean_loss, learning_rate(step, steps, lr, budget.fraction), rate, budget.describe(),
                   "" if cpu_seconds else "  ETA %d min" % ((steps - step) / rate / 60)))
            tick, running = time.monotonic(), []
        if step % eval_every == 0 or last:
            if context.is_main:
                exact, vloss = validate(model, vocab, limits, val, side, precision=precision)
                better = vloss < record["val_loss"]
                log("val at step %d: exact %.3f  loss %.4f%s"
                    % (step, exact, vloss, "  (best so far)" if better else ""))
                if better:
                    record = {"step": step, "val_exact": exact, "val_loss": vloss,
                              "cpu_seconds": round(budget.spent, 1)}
                    config["training"]["selected"] = record
                    predictor.save_weights(model, config, os.path.join(out, WEIGHTS))
                _save_checkpoint(ckpt_path, model, optimizer, generator, rng, step, record, cfg, history, budget.spent)
            context.barrier()
            tick = time.monotonic()
    log("stopped at step %d after %.0f CPU s of training steps%s" % (
        step, budget.spent, " (the budget)" if budget.exhausted else ""))
    log("best: step %d, val exact %.3f, val loss %.4f -> %s" % (record["step"], record["val_exact"], record["val_loss"],
                                                              os.path.join(out, WEIGHTS)))
    return record


def _save_checkpoint(path, model, optimizer, generator, rng, step, record, cfg, history, spent):
    import torch

    from freecad_img2cad import files

    state = {"model": model.state_dict(), "optimizer": optimizer.state_dict(), "generator": generator.get_state(),
             "rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(), "step": step, "best": record,
             "model_config": cfg.to_dict(), "history": history, "cpu_seconds": spent}
    with files.atomic_path(path) as tmp:
        torch.save(state, tmp)


def _data_settings(root):
    settings = dataset.read_json(os.path.join(root, dataset.CONFIG_FILE))
    objects = dataset.read_json(os.path.join(root, dataset.MANIFEST_FILE))["n"]
    return {"path": root, "objects": objects, **{k: dataset.setting(settings, k) for k in dataset.SETTINGS}}

