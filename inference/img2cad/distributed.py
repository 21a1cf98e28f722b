"""The process group of data-parallel training under torchrun.

`init` reads torchrun's environment (WORLD_SIZE, RANK, LOCAL_RANK, MASTER_ADDR/PORT). Without it,
or with one process, there is no process group and every collective below returns at once, so a
single process trains exactly as it does without this module. With several processes, every
global batch of --batch examples is split by rank (`share`), DDP averages the gradients, rank 0
alone validates and writes files, and the others wait for it at a barrier.
"""

import os
from dataclasses import dataclass

import numpy as np
import torch
import torch.distributed as dist


@dataclass(frozen=True)
class Context:
    rank: int = 0
    world: int = 1
    device: torch.device = torch.device("cpu")
    backend: str = ""  # "gloo" or "nccl"; empty without a process group

    @property
    def is_main(self):
        """Rank 0: the process that validates, writes the outputs and prints."""
        return self.rank == 0

    def describe(self):
        return "data-parallel: world size %d (%s on %s), each step's --batch examples split over the ranks" % (
            self.world, self.backend, self.device.type)

    def main_only(self, log):
        """`log` on rank 0 and silence elsewhere, so N processes print one log."""
        return log if self.is_main else lambda line: None

    def share(self, items):
        """This rank's disjoint share of a global batch: every world-th item from its rank on."""
        return items[self.rank::self.world]

    def seed_own_stream(self, seed, step):
        """Ranks other than 0 draw dropout and noise from their own torch stream (seed, rank, step);
        rank 0 keeps the stream a single process has (seeded or restored by the caller)."""
        if self.rank:
            torch.manual_seed(int(np.random.SeedSequence([seed, self.rank, step]).generate_state(1)[0]))

    def wrap(self, model, **options):
        """`model` in DistributedDataParallel (it broadcasts rank 0's parameters); unchanged alone."""
        if self.world == 1:
            return model
        ids = [self.device.index] if self.device.type == "cuda" else None
        return torch.nn.parallel.DistributedDataParallel(model, device_ids=ids, **options)

    def all_reduce_mean(self, value):
        """The mean of a number over the ranks (e.g. the train loss to log)."""
        if self.world == 1:
            return value
        total = torch.tensor([float(value)], dtype=torch.float64, device=self.device)
        dist.all_reduce(total)
        return float(total) / self.world

    def barrier(self):
        """Wait until every rank is here (while rank 0 validates and writes)."""
        if self.world > 1:
            dist.barrier(device_ids=[self.device.index] if self.device.type == "cuda" else None)

    def close(self):
        if self.world > 1 and dist.is_initialized():
            dist.destroy_process_group()

    def __enter__(self):
        return self

    def __exit__(self, *error):
        """Leave the process group on every exit, errors included; torchrun then stops the other ranks."""
        self.close()


def init(cuda=True):
    """This process's context: torchrun's process group when WORLD_SIZE > 1, else one process.
    nccl and this rank's GPU when `cuda` and a GPU is present; gloo on CPU (`cuda=False`: the
    training runs on CPU even on a GPU box)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    gpu = cuda and torch.cuda.is_available()
    device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0"))) if gpu else torch.device("cpu")
    if gpu:
        torch.cuda.set_device(device)
    if world == 1:
        return Context(device=device)
    backend = "nccl" if gpu else "gloo"
    dist.init_process_group(backend)
    return Context(dist.get_rank(), world, device, backend)
