"""A rich progress bar that costs nothing when switched off."""

from __future__ import annotations

import time
from typing import Any


class Progress:
    """``with Progress(show, total_episodes, label) as bar: bar.update(step, stats)``."""

    #: redraw at most this often: the training loop calls update every env step
    REFRESH_S = 0.25

    def __init__(self, show: bool, total_episodes: int, label: str) -> None:
        self.show = show
        self.total = total_episodes
        self.label = label
        self._last = 0.0
        self._bar: Any = None

    def __enter__(self) -> Progress:
        if self.show:
            from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn
            from rich.progress import Progress as RichProgress

            self._bar = RichProgress(
                TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                TextColumn("{task.fields[note]}"), transient=False,
            )
            self._bar.start()
            self._task = self._bar.add_task(self.label, total=self.total, note="")
        return self

    def update(self, step: int, stats: dict[str, Any]) -> None:
        if self._bar is None:
            return
        now = time.perf_counter()
        if now - self._last < self.REFRESH_S:
            return
        self._last = now
        self._bar.update(self._task, completed=sum(stats["episodes"]), note=f"step {step}, {stats['active']} seeds learning")

    def advance(self) -> None:
        if self._bar is not None:
            self._bar.advance(self._task)

    def __exit__(self, *exc: Any) -> None:
        if self._bar is not None:
            self._bar.update(self._task, note="done")
            self._bar.stop()
