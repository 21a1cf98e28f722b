"""Training the TrAssembler on a generated dataset with ground-truth structure.

The held-out styles (data.dataset.HELDOUT_STYLES) are left out of the train and val splits, so
that the benchmark's held-out objects stay unseen. The image side is the encoder kind's
(inputs.py): pixels for cnn and dinov2, the frozen EfficientNet-Lite0's cached maps for
efficientnet-lite0, which training reads from the dataset's feature cache and never computes.
Model selection uses the val split only: every `val_every` steps the loss on a fixed set
of val batches (fixed noise and times, so it is comparable across evaluations) decides
whether the weights become the new best (`<out>/assembler.{safetensors,json}`).
The learning rate warms up, then follows a cosine to a tenth of --lr at --steps, or at the end
of the `cpu_seconds` budget of training-step CPU time (cpu_budget.py) when that comes first.
`<out>/last.pt` holds everything needed to resume (model, optimiser, step, random states).
A GPU is used when present. Under torchrun (img2cad.distributed) every rank draws the same global
batch of --batch examples and trains on its share, the logged train loss is the mean over the
ranks, and rank 0 alone validates and writes the files.
"""

import json
import math
import os
import sys
import time
from dataclasses import dataclass

import numpy as np
import torch

from freecad_img2cad import files, program

from ..cpu_budget import CpuBudget
from ..data import dataset
from . import OUTPUTS, encoding, examples, flow, inputs, weights
from .model import ModelConfig, TrAssembler, minilm_table

LOG_FILE = "train.log"
LAST = "last.pt"
BEST_STEM = "assembler"
VAL_BATCHES = 4
WARMUP = 100
MIN_LR_RATIO = 0.1


@dataclass(frozen=True)
class TrainConfig:
    data: str
    category: str
    out: str
    steps: int = 2000
    seed: int = 0
    batch: int = 8
    lr: float = 3e-4
    weight_decay: float = 1e-2
    clip: float = 1.0
    variant: str = "full"
    row_depth: int = 2  # the model's depths (ModelConfig); a flat model has row + global blocks
    global_depth: int = 2
    part_code_in_rows: bool = False
    x0_weight: float = 1.0  # weight of the x0 squared-error term beside the GM-NLL (flow.loss)
    output: str = OUTPUTS[0]  # how the flow head's values are read (model.py)
    init: str = ""  # start from these weights (initial_weights)
    val_every: int = 200
    image_encoder: str = "cnn"
    image_folder: str = ""
    precision: str = "auto"  # auto: bf16 autocast on CUDA; fp32 on CPU, where bf16 measured slower for this model
    resume: bool = False
    threads: int = 0
    cpu_seconds: float = None  # also stop when the training steps have used this much CPU time
    command: str = ""


def data_seed(root):
    path = os.path.join(root, "dataset.json")
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f).get("seed")
    except (OSError, ValueError):
        return None


def train(cfg, context, log=print):
    """Run (or resume) training; returns the best val loss (rank 0's: the others do not validate).
    `context`: the process group (distributed.init). Raises ValueError on bad input."""
    examples.check_category(cfg.category)
    if cfg.steps < 1 or cfg.batch < 1 or cfg.val_every < 1 or not cfg.lr > 0:
        raise ValueError("--steps, --batch and --val-every must be positive and --lr above 0")
    if cfg.row_depth < 1 or cfg.global_depth < 1:
        raise ValueError("--row-depth and --global-depth must be at least 1")
    if cfg.cpu_seconds is not None and not cfg.cpu_seconds > 0:
        raise ValueError("--cpu-seconds must be positive, got %g" % cfg.cpu_seconds)
    if cfg.batch < context.world:
        raise ValueError("--batch (%d) must be at least the number of processes (%d)" % (cfg.batch, context.world))
    device, log = context.device, context.main_only(log)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    model_cfg = ModelConfig(cfg.category, cfg.variant, row_depth=cfg.row_depth, global_depth=cfg.global_depth,
                            part_code_in_rows=cfg.part_code_in_rows,
                            image_encoder=cfg.image_encoder, image_folder=cfg.image_folder,
                            image_encoder_id=_frozen_encoder_id(cfg.image_encoder),
                            vocabulary=program.VOCABULARY[cfg.category], output=cfg.output)
    side = inputs.for_config(model_cfg)
    train_set = examples.load_split(cfg.data, "train", cfg.category, side, styles="training")
    val_set = examples.load_split(cfg.data, "val", cfg.category, side, styles="training")
    log("data: %d train and %d val objects from %s, held-out styles left out"
        % (len(train_set), len(val_set), cfg.data))
    standardiser = encoding.Standardiser.fit([(e.template, e.values) for e in train_set])
    table = minilm_table(model_cfg.vocabulary, cfg.category) if model_cfg.semantic else None
    model = TrAssembler(model_cfg, table)
    started_from = ""
    if cfg.init:
        standardiser, meta = initial_weights(model, cfg.init, log)
        # the start's own record, so these weights say how to rebuild it without shipping it
        started_from = {"path": cfg.init, "id": meta["id"], "training": meta.get("training")}
    model = model.to(device)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    # one stream on every rank, so they draw the same global batch ([seed, 0]: what one process always drew)
    rng = np.random.default_rng([cfg.seed, 0])
    step, best, history, spent = 0, float("inf"), [], 0.0
    last_path = os.path.join(cfg.out, LAST)
    if cfg.resume and os.path.exists(last_path):
        state = torch.load(last_path, map_location=device, weights_only=False)
        if state["config"] != _resumable(cfg):
            raise ValueError("%s was trained with other settings (%s); use another --out or the same settings"
                             % (last_path, state["config"]))
        model.load_weights(state["model"])
        opt.load_state_dict(state["optimizer"])
        step, best, history, spent = state["step"], state["best"], state["history"], state.get("cpu_seconds", 0.0)
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        log("resumed at step %d (best val %.4f)" % (step, best))
    context.seed_own_stream(cfg.seed, step)
    net = context.wrap(model, find_unused_parameters=True)  # the regression head leaves log_std unused
    if context.world > 1:
        log(context.describe())
    autocast = cfg.precision == "bf16" or (cfg.precision == "auto" and device.type == "cuda")
    val_batches = [examples.batch_of(val_set[k::VAL_BATCHES], standardiser, side).to(device)
                   for k in range(min(VAL_BATCHES, len(val_set)))]
    extra = {"training": {"command": cfg.command, "data": os.path.abspath(cfg.data), "data_seed": data_seed(cfg.data),
                          "train_samples": len(train_set), "val_samples": len(val_set), "steps": cfg.steps,
                          "batch": cfg.batch, "lr": cfg.lr, "schedule": "warmup-cosine", "x0_weight": cfg.x0_weight,
                          "init": started_from, "seed": cfg.seed, "world_size": context.world,
                          "cpu_seconds": cfg.cpu_seconds,
                          "heldout_styles_excluded": list(dataset.HELDOUT_STYLES.get(cfg.category, ()))}}
    started, first = time.time(), step
    budget = CpuBudget(cfg.cpu_seconds, context, spent)
    model.train()
    while step < cfg.steps and not budget.exhausted:
        with budget.step():
            pick = rng.choice(len(train_set), size=min(cfg.batch, len(train_set)), replace=False)
            # one random transform per batch, whatever its size: the ranks' rng stay in step
            batch = examples.batch_of([train_set[i] for i in context.share(pick)], standardiser, side, rng).to(device)
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=autocast):
                value = flow.loss(_Wrapped(net, model), batch, flow.SHIFT, x0_weight=cfg.x0_weight)
            opt.zero_grad(set_to_none=True)
            value.backward()
            for group in opt.param_groups:
                group["lr"] = learning_rate(cfg, step, budget.fraction)
            loss_value = context.all_reduce_mean(value.item())
            torch.nn.utils.clip_grad_norm_(params, cfg.clip)
            opt.step()
            step += 1
        last = step == cfg.steps or budget.exhausted
        if context.is_main:
            _progress(step, cfg.steps, loss_value, time.time() - started, step - first, budget)
        if step % cfg.val_every == 0 or last:
            if context.is_main:
                val = validation_loss(model, val_batches, cfg.x0_weight)
                model.train()
                improved = val < best
                best = min(best, val)
                history.append({"step": step, "train_loss": round(loss_value, 5), "val_loss": round(val, 5),
                                "seconds": round(time.time() - started, 1), "cpu_seconds": round(budget.spent, 1)})
                extra["training"].update(best_step=step if improved else extra["training"].get("best_step"),
                                         best_val_loss=round(best, 5),
                                         seconds=round(time.time() - started, 1))
                if improved:
                    extra["training"]["best_cpu_seconds"] = round(budget.spent, 1)
                    weights.save(os.path.join(cfg.out, BEST_STEM), model, standardiser, flow.SHIFT, extra)
                _save_last(last_path, model, opt, step, best, history, rng, cfg, budget.spent)
                _append_log(cfg.out, history[-1])
                sys.stderr.write("\n")
                log("step %d: train %.4f val %.4f%s" % (step, loss_value, val, " (best)" if improved else ""))
            context.barrier()
    log("stopped at step %d after %.0f CPU s of training steps%s"
        % (step, budget.spent, " (the budget)" if budget.exhausted else ""))
    return best


def _frozen_encoder_id(kind):
    """The weights id of the frozen encoder whose cached features the model reads ("" for the others)."""
    if kind != "efficientnet-lite0":
        return ""
    from ..features.efficientnet import WEIGHTS_ID

    return WEIGHTS_ID


def initial_weights(model, stem, log=print):
    """Copy trained weights of the same category and shape into `model`; returns their
    standardiser, which the copied layers expect, and their metadata. Regression weights may start a flow model (its
    output preconditioned): the single value is copied into every mixture component, with a little
    noise so the components can part. Why: trained from scratch, the flow model's estimate from pure
    noise stays far behind a regression head's (its image pathway learns slowly). Also returns the
    starting weights' metadata."""
    source, standardiser, _, meta = weights.load(stem, model.config.category)
    config, own = source.config, model.config
    shape = ("width", "heads", "row_depth", "global_depth", "part_code_in_rows", "ffn", "image_encoder",
             "flat", "semantic")
    differ = [name for name in shape if getattr(config, name) != getattr(own, name)]
    if differ:
        raise ValueError("%s: a %s model cannot start a %s model: their %s differ"
                         % (stem, config.variant, own.variant, ", ".join(differ)))
    if own.regression and not config.regression:
        raise ValueError("%s: flow weights cannot start a regression head" % stem)
    if config.regression and not own.regression and own.output != "preconditioned":
        raise ValueError("%s: regression weights can only start a flow model with --output preconditioned" % stem)
    state = source.weights()
    target = model.weights()
    head = "head.2."
    for name in (head + "weight", head + "bias"):
        if state[name].shape != target[name].shape:
            k = target[name].shape[0] // state[name].shape[0]
            tiled = state[name].repeat((k,) + (1,) * (state[name].dim() - 1))
            state[name] = tiled + 1e-2 * tiled.std() * torch.randn(tiled.shape)
    model.load_weights(state)
    log("init: weights of %s" % meta["id"])
    return standardiser, meta


def learning_rate(cfg, step, budget_fraction=0.0):
    """Linear warm-up over the first WARMUP steps, then cosine decay to MIN_LR_RATIO·lr at --steps
    or when the share `budget_fraction` of a CPU budget is used up, whichever comes first: the
    decay settles the flow head, which a constant rate leaves noisy at the end of a short run."""
    warmup = min(WARMUP, max(1, cfg.steps // 10))
    if step < warmup:
        return cfg.lr * (step + 1) / warmup
    progress = min(1.0, max((step - warmup) / max(1, cfg.steps - warmup), budget_fraction))
    return cfg.lr * (MIN_LR_RATIO + (1.0 - MIN_LR_RATIO) * 0.5 * (1.0 + math.cos(math.pi * progress)))


class _Wrapped:
    """Lets flow.loss call a DDP-wrapped network while reading the plain model's config."""

    def __init__(self, net, model):
        self.net, self.config = net, model.config

    def __call__(self, *args):
        return self.net(*args)


@torch.no_grad()
def validation_loss(model, batches, x0_weight=0.0):
    """Mean loss over fixed val batches with fixed noise: comparable from one call to the next."""
    model.eval()
    total = 0.0
    for k, batch in enumerate(batches):
        gen = torch.Generator(device=batch.values.device).manual_seed(1000 + k)
        total += float(flow.loss(model, batch, flow.SHIFT, generator=gen, x0_weight=x0_weight))
    return total / len(batches)


def _resumable(cfg):
    d = dict(cfg.__dict__)
    for key in ("steps", "cpu_seconds", "resume", "threads", "command", "val_every"):
        d.pop(key)
    return d


def _save_last(path, model, opt, step, best, history, rng, cfg, spent):
    state = {"model": model.weights(), "optimizer": opt.state_dict(), "step": step, "best": best,
             "history": history, "rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
             "config": _resumable(cfg), "cpu_seconds": spent}
    with files.atomic_path(path) as tmp:
        torch.save(state, tmp)


def _append_log(out, record):
    with open(os.path.join(out, LOG_FILE), "a", encoding="utf-8") as f:
        f.write(json.dumps(record) + "\n")


def _progress(step, total, loss, seconds, done, budget):
    """The progress bar: of the steps, or of the CPU budget when there is one."""
    rate = done / seconds if seconds > 0 else 0.0
    eta = (total - step) / rate if rate > 0 else 0.0
    filled = int(30 * min(1.0, budget.fraction if budget.seconds else step / total))
    sys.stderr.write("\r[%s%s] %d/%d  loss %.4f  %.2f steps/s  %s" % (
        "#" * filled, "." * (30 - filled), step, total, loss, rate,
        budget.describe() if budget.seconds else "ETA %d:%02d" % (eta // 60, eta % 60)))
    sys.stderr.flush()
