"""A training run's budget of CPU seconds (`--cpu-seconds S` of both model stages), so that the
arms of an A/B get equal compute whatever else the machine runs.

Only the training steps count, as process CPU time: validation, data loading and other jobs on
the machine do not. Under torchrun the budget is the ranks' mean, so that every rank sets the
same learning rate and stops at the same step. The schedules use `fraction` as their progress
when it is ahead of the step count, so the decay ends with the budget.
"""

import contextlib
import time


class CpuBudget:
    """`seconds` None: no budget (`fraction` stays 0). `spent`: what a resumed run had used."""

    def __init__(self, seconds, context, spent=0.0):
        self.seconds, self.context, self.spent = seconds, context, spent
        self.fraction = spent / seconds if seconds else 0.0

    @contextlib.contextmanager
    def step(self):
        """Counts the CPU time of the block (one training step) against the budget."""
        started = time.process_time()
        yield
        self.spent += time.process_time() - started
        if self.seconds:  # a collective: every rank calls it once per step
            self.fraction = self.context.all_reduce_mean(self.spent) / self.seconds

    @property
    def exhausted(self):
        return self.fraction >= 1.0

    def describe(self):
        """"123 CPU s" or "123 CPU s of 600", for progress lines."""
        return "%.0f CPU s%s" % (self.spent, " of %.0f" % self.seconds if self.seconds else "")
