"""Stage 1 training step time by image size and precision; prints a Markdown table.

    .venv/bin/python benchmarks/bench_stage1_train.py [--sizes 64 96 128] [--batch 16] [--tokens 200]
                                                      [--threads 1] [--repeats 5]

One optimiser step (forward, cross-entropy, backward, AdamW) of the shipped model shape on
random images and token sequences of a typical structure's length. fp32 and bf16 autocast
alternate step by step, so both see the same machine load; the first step of each is
dropped (allocation), the rest give the median. This is what chose `--precision auto`
(= fp32 on CPU).
"""

import argparse
import os
import statistics
import sys
import time

import torch
import torch.nn.functional as F

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO not in sys.path:
    sys.path.insert(0, REPO)

from img2cad.stage1 import tokens  # noqa: E402
from img2cad.stage1.model import ModelConfig, StructureModel  # noqa: E402


def step_seconds(model, optimizer, images, seqs, bf16):
    start = time.perf_counter()
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        logits = model(images, seqs[:, :-1])
        loss = F.cross_entropy(logits.float().reshape(-1, logits.shape[-1]), seqs[:, 1:].reshape(-1))
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    return time.perf_counter() - start


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[64, 96, 128])
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--tokens", type=int, default=200)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    vocab = len(tokens.Vocabulary())
    print("| image px | fp32 s/step | bf16 s/step | bf16 / fp32 |")
    print("|---|---|---|---|")
    for size in args.sizes:
        model = StructureModel(ModelConfig(vocab_size=vocab, image_size=size))
        optimizer = torch.optim.AdamW(model.parameters())
        images = torch.randn(args.batch, 3, size, size)
        seqs = torch.randint(3, vocab, (args.batch, args.tokens))
        times = {False: [], True: []}
        for _ in range(args.repeats + 1):
            for bf16 in (False, True):
                times[bf16].append(step_seconds(model, optimizer, images, seqs, bf16))
        fp32, bf16 = (statistics.median(times[k][1:]) for k in (False, True))
        print("| %d | %.3f | %.3f | %.2f |" % (size, fp32, bf16, bf16 / fp32), flush=True)


if __name__ == "__main__":
    main()
