"""Stopping when the instances agree (``PivotConfig.agree_stop``).

After each iteration every running instance reports its current answer and waits until all
running instances have reported that iteration; then one decision is taken for all of them:
stop if every instance's answer (a stopped instance's last one included) lies within
``fraction`` of the space's extent, on every dimension, of their common mean. The
instances go in step one iteration at a time, so the decision does not depend on the order
calls complete in, and a run with the same seed and answers stops at the same iteration.
"""

from __future__ import annotations

import asyncio

import numpy as np


class Agreement:
    """The shared check of ``instances`` instances; ``extent`` is the space's size per
    dimension."""

    def __init__(self, instances: int, fraction: float, extent: np.ndarray) -> None:
        self.fraction = float(fraction)
        self.extent = np.maximum(np.asarray(extent, float), 1e-12)
        self.running = set(range(instances))
        self.latest: dict[int, np.ndarray | None] = dict.fromkeys(range(instances))
        self._reported: dict[int, set[int]] = {}
        self._decided: dict[int, bool] = {}
        self._events: dict[int, asyncio.Event] = {}

    async def report(self, instance: int, iteration: int, answer: np.ndarray | None) -> bool:
        """Record ``instance``'s answer after ``iteration``; True when all instances agree
        (every one should stop), once every running instance has reported it."""
        self.latest[instance] = None if answer is None else np.asarray(answer, float)
        self._reported.setdefault(iteration, set()).add(instance)
        event = self._events.setdefault(iteration, asyncio.Event())
        self._decide(iteration)
        await event.wait()
        return self._decided[iteration]

    def leave(self, instance: int, answer: np.ndarray | None) -> None:
        """``instance`` has stopped (its last answer stays in the check); nobody waits on it."""
        self.running.discard(instance)
        if answer is not None:
            self.latest[instance] = np.asarray(answer, float)
        for iteration in list(self._events):
            self._decide(iteration)

    def agreed(self) -> bool:
        """Whether every instance has an answer within ``fraction`` of their common mean."""
        answers = list(self.latest.values())
        if any(a is None for a in answers):
            return False
        stacked = np.stack(answers)  # type: ignore[arg-type]
        off = np.abs(stacked - stacked.mean(axis=0)) / self.extent
        return bool(off.max() <= self.fraction)

    def _decide(self, iteration: int) -> None:
        if iteration in self._decided or not self.running <= self._reported[iteration]:
            return
        self._decided[iteration] = self.agreed()
        self._events[iteration].set()
