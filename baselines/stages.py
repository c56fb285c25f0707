"""The stages of one command as a plan: what each needs, the trainings on the longest chain after each, and the
order in which the ready ones are handed out (:class:`baselines.scheduler.Scheduler` runs them; its module
docstring says why this order)."""

from __future__ import annotations

import dataclasses
import heapq
import itertools
from collections.abc import Callable, Iterable
from typing import Any

__all__ = ["ReadyStages", "Stage", "chains", "needed_by"]


@dataclasses.dataclass
class Stage:
    """One stage: ``func(arg)`` once the stages ``after`` have finished."""

    label: str
    func: Callable[[Any], Any]
    arg: Any
    after: tuple[str, ...]  # labels of the stages it needs, all added before it
    long: bool  # a training: minutes to hours


def needed_by(stages: dict[str, Stage]) -> dict[str, list[str]]:
    """Per stage, the stages that need it directly, in the order added."""
    needed: dict[str, list[str]] = {label: [] for label in stages}
    for stage in stages.values():
        for a in stage.after:
            needed[a].append(stage.label)
    return needed


def chains(stages: dict[str, Stage]) -> dict[str, int]:
    """Per stage, the number of long stages on its longest chain of stages to run (itself and those that need
    it, directly or not): the first key of the order in which ready stages are handed out."""
    needed, chain = needed_by(stages), {}
    for stage in reversed(stages.values()):  # a stage's dependents were added after it
        chain[stage.label] = int(stage.long) + max((chain[d] for d in needed[stage.label]), default=0)
    return chain


class ReadyStages:
    """The stages whose needs have finished and that were not handed out yet, in the order they go: the most long
    stages on their chain first (:func:`chains`; ``by_chain`` false: all alike), then the first to become
    ready."""

    def __init__(self, stages: dict[str, Stage], by_chain: bool = True) -> None:
        self._needed_by, self._chains = needed_by(stages), chains(stages) if by_chain else None
        self._waiting = {label: set(stage.after) for label, stage in stages.items()}
        self._heap: list[tuple[int, int, str]] = []  # (-chain, when it became ready, label)
        self._order = itertools.count()
        self._push(stages)

    def _push(self, labels: Iterable[str]) -> None:
        for label in labels:
            if not self._waiting[label]:
                heapq.heappush(self._heap, (-self._chains[label] if self._chains else 0, next(self._order), label))

    def __len__(self) -> int:
        return len(self._heap)

    def pop(self) -> str:
        """The next stage to hand out (it leaves the queue)."""
        return heapq.heappop(self._heap)[2]

    def finished(self, label: str) -> None:
        """Stage ``label`` finished: each stage that needs it joins the queue once all it needs has finished."""
        for d in self._needed_by[label]:
            self._waiting[d].discard(label)
        self._push(self._needed_by[label])
