"""The initialization's stages on the terminal: one progress bar per stage, each timed."""

from __future__ import annotations

import time
from contextlib import contextmanager

from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn


class Stages:
    """Times each stage and drives one rich progress bar per stage (or stays silent)."""

    def __init__(self, progress: bool):
        self.progress = None
        if progress:
            self.progress = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/"
                                     "{task.total}"), TimeElapsedColumn(), transient=False)
        self.times: dict[str, float] = {}

    def __enter__(self):
        if self.progress:
            self.progress.start()
        return self

    def __exit__(self, *exc):
        if self.progress:
            self.progress.stop()

    @contextmanager
    def stage(self, name: str, total: int = 1):
        task = self.progress.add_task(name, total=total) if self.progress else None
        t0 = time.perf_counter()

        def advance(_=None, description: str | None = None):
            if task is not None:
                self.progress.update(task, advance=1 if description is None else 0,
                                     description=f"{name}: {description}" if description else None)

        try:
            yield advance
        finally:
            self.times[name] = round(time.perf_counter() - t0, 3)
            if task is not None:
                self.progress.update(task, completed=total, description=name)
