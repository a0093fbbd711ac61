"""How long a training run will take, from a few measured steps, printed before it starts.

Any config can ask for it: ``train.estimate_steps`` = N > 0 times N training steps of each
stage and N evaluation batches (after one warm-up call each, data loading included) and
extrapolates to the run's epochs, batches and validation passes; ``train.budget_minutes``
(0 = none) is the time the config is sized for, printed beside the estimate with a warning
when the estimate exceeds it. The numbers are wall-clock seconds on this machine at this
moment: a loaded machine gives a longer estimate than an idle one (the load average is
printed with it). :meth:`fashionnet.train.Trainer.estimate` takes the measurements (and
undoes them: weights, BatchNorm statistics and RNG streams are restored, so a run with an
estimate computes exactly what it computes without one).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from fashionnet._checks import check_int

SECONDS_PER_MINUTE = 60.0


def seconds_per_call(call: Callable[[object], object], batches: Iterable, steps: int) -> float:
    """Mean wall time of ``call(batch)`` (fetching the batch included) over
    ``steps`` batches of ``batches`` after one warm-up batch; fewer when there are fewer
    batches (a single batch is timed with its warm-up)."""
    steps = check_int("steps", steps, 1)
    iterator = iter(batches)
    began = time.perf_counter()
    try:
        call(next(iterator))
    except StopIteration:
        raise ValueError("batches must yield at least one batch, got none") from None
    warm = time.perf_counter()
    done = 0
    for batch in iterator:
        call(batch)
        done += 1
        if done == steps:
            break
    ended = time.perf_counter()
    if done == 0:
        return ended - began
    return (ended - warm) / done


@dataclass(frozen=True)
class TrainingEstimate:
    """Measured seconds per step and the run's counts; times in seconds.

    ``step_seconds`` {stage: seconds per training batch}, ``eval_seconds`` per evaluation
    batch; ``batches`` per training epoch, ``val_batches`` and ``test_batches`` per pass;
    ``epochs`` {stage: epochs} (stage 2: the most early stopping allows)."""

    step_seconds: dict[int, float]
    eval_seconds: float
    batches: int
    val_batches: int
    test_batches: int
    epochs: dict[int, int]

    def stage_seconds(self, stage: int) -> float:
        """One stage: its epochs of training batches and a validation pass each."""
        per_epoch = self.step_seconds.get(stage, 0.0) * self.batches
        per_epoch += self.eval_seconds * self.val_batches
        return self.epochs[stage] * per_epoch

    @property
    def total_seconds(self) -> float:
        """Both stages and the final test-split evaluation (figures not counted)."""
        test = self.eval_seconds * self.test_batches
        return sum(self.stage_seconds(s) for s in self.epochs) + test

    def describe(self, budget_minutes: float = 0.0) -> str:
        """The lines printed before training."""
        minutes = self.total_seconds / SECONDS_PER_MINUTE
        steps = ", ".join(f"stage {s} {t:.2f} s" for s, t in sorted(self.step_seconds.items()))
        load = ", ".join(f"{v:.1f}" for v in os.getloadavg()) if hasattr(os, "getloadavg") else ""
        lines = [
            f"time estimate: {minutes:.1f} min (stage 1 {self.stage_seconds(1) / 60:.1f} min, "
            f"stage 2 at most {self.stage_seconds(2) / 60:.1f} min, test "
            f"{self.eval_seconds * self.test_batches / 60:.1f} min)",
            f"  measured per training batch: {steps}; per evaluation batch "
            f"{self.eval_seconds:.2f} s; {self.batches} batches per epoch, epochs "
            + ", ".join(f"stage {s} {n}" for s, n in sorted(self.epochs.items()))
            + (f"; load average {load}" if load else ""),
        ]
        if budget_minutes > 0:
            verdict = "within" if minutes <= budget_minutes else "OVER"
            lines.append(f"  {verdict} the config's budget of {budget_minutes:g} min")
        return "\n".join(lines)
