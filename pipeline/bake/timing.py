"""Wall time per bake stage, and the progress bar over tiles."""

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager

StageTimer = Callable[[str], AbstractContextManager]


class Stages:
    """Wall time per stage in seconds, accumulated (tiles add up).

    Attributes
    ----------
    timings : dict of str to float
        Seconds per stage name, in the order the stages first ran.
    """

    def __init__(self) -> None:
        self.timings: dict[str, float] = {}

    def add(self, name: str, seconds: float) -> None:
        """Count ``seconds`` more towards stage ``name``."""
        self.timings[name] = self.timings.get(name, 0.0) + seconds

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, time.perf_counter() - start)

    @contextmanager
    def parallel(self) -> Iterator[StageTimer]:
        """Time a section run by several threads.

        Yields a thread-safe stage timer. The section's wall time is shared out among its stages in
        proportion to the CPU time threads spent in each (``time.thread_time``: waiting for a core
        or the GIL does not count), so that the stage times still add up to the wall time.
        """
        busy: dict[str, float] = {}
        lock = threading.Lock()

        @contextmanager
        def timer(name: str) -> Iterator[None]:
            start = time.thread_time()
            try:
                yield
            finally:
                spent = time.thread_time() - start
                with lock:
                    busy[name] = busy.get(name, 0.0) + spent

        start = time.perf_counter()
        try:
            yield timer
        finally:
            wall = time.perf_counter() - start
            total = sum(busy.values())
            for name, spent in busy.items():
                self.add(name, wall * spent / total if total > 0 else 0.0)


class Progress:
    """A rich progress bar over ``total`` steps, or nothing when quiet (or a single step)."""

    def __init__(self, quiet: bool, total: int, label: str) -> None:
        self.bar = None
        if not quiet and total > 1:
            from rich.progress import Progress as RichProgress

            self.bar = RichProgress(transient=True)
            self.bar.start()
            self.task = self.bar.add_task(label, total=total)

    def advance(self) -> None:
        """One step done."""
        if self.bar:
            self.bar.advance(self.task)

    def close(self) -> None:
        """Remove the bar."""
        if self.bar:
            self.bar.stop()
