"""When the training loop evaluates, saves, logs, writes a video and updates.

In the style of DreamerV3's `embodied/core/when.py` (danijar/dreamerv3): a schedule is a
small object called with the step count that says whether (`Every`) or how many times
(`Ratio`) to act now. Two differences keep `dreamsac train`'s counting as it was:

- `Every` counts from the step it last fired at, not from a grid of multiples of `every`
  (with N environments the step moves by N, so a grid would drift from the old loop's), and
  it never fires at its starting step (DreamerV3's `initial=True` does).
- `Ratio` carries its fractional credit as one float, fed the new steps, because the trainer
  counts only the steps taken once prefill and replay allow updates, and checkpoints the
  credit as `counters.credit` (see `dreamsac.runs`).
"""

from __future__ import annotations


class Every:
    """Fires once at least `every` steps have passed since it last fired, or since `start`;
    `every=0` never fires. `last` is the step it last fired at (or `start`)."""

    def __init__(self, every: int, start: int = 0):
        self.every, self.last = int(every), int(start)

    def __call__(self, step: int) -> bool:
        if self.every and step - self.last >= self.every:
            self.last = step
            return True
        return False


class Ratio:
    """How many times to act for `steps` new steps at one act per `every` steps, fractions
    carried over in `credit` (DreamerV3's train ratio: `every` = B * T / train_ratio agent
    steps per update, so updates replay train_ratio steps per agent step on average)."""

    def __init__(self, every: float, credit: float = 0.0):
        if every <= 0:
            raise ValueError(f"Ratio needs every > 0, got {every}")
        self.every, self.credit = every, credit

    def __call__(self, steps: int) -> int:
        self.credit += steps / self.every
        count = 0
        while self.credit >= 1.0:  # one subtraction per act, as the old loop did (same floats)
            self.credit -= 1.0
            count += 1
        return count
