"""Numbered, timed steps with one log line each, and the CPU seconds they took."""

from __future__ import annotations

import logging
import resource
import time

log = logging.getLogger(__name__)


def cpu_seconds() -> float:
    """CPU time (user + system) of this process and of its finished children (build workers,
    data-loader workers). Beside other load a step's wall time grows, its CPU time barely does."""
    me, children = (resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))
    return me.ru_utime + me.ru_stime + children.ru_utime + children.ru_stime


class Steps:
    """Numbered, timed steps with one log line each; remembers each step's wall and CPU seconds.

    `with steps("build"): …` logs "demo 2/9: build", runs the block and logs its seconds."""

    def __init__(self, title: str, total: int) -> None:
        self.title, self.total, self.number = title, total, 0
        self.seconds: dict[str, float] = {}
        self.cpu_seconds: dict[str, float] = {}

    def __call__(self, name: str) -> _Timer:
        self.number += 1
        log.info("%s %d/%d: %s", self.title, self.number, self.total, name)
        return _Timer(self, name)


class _Timer:
    def __init__(self, steps: Steps, name: str) -> None:
        self.steps, self.name = steps, name

    def __enter__(self) -> None:
        self.start, self.start_cpu = time.perf_counter(), cpu_seconds()

    def __exit__(self, *exc) -> None:
        if exc[0] is None:
            s = self.steps
            s.seconds[self.name] = time.perf_counter() - self.start
            s.cpu_seconds[self.name] = cpu_seconds() - self.start_cpu
            log.info(
                "%s %d/%d: %s done in %.0f s (CPU %.0f s)",
                s.title,
                s.number,
                s.total,
                self.name,
                s.seconds[self.name],
                s.cpu_seconds[self.name],
            )
