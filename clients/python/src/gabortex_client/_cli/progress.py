"""The progress bar of a job followed from the command line."""

from __future__ import annotations

import sys
from typing import Any, TextIO

from .._models import Job


class ProgressBar:
    """Job progress on stderr: rich when installed and stderr is a terminal, else a plain
    bar redrawn in place (a terminal) or one line per 10 % (a log)."""

    def __init__(self, label: str, enabled: bool = True, stream: TextIO | None = None) -> None:
        self.label = label
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._rich: Any = None
        self._task: Any = None
        self._shown = -1

    def __call__(self, job: Job) -> None:
        if not self.enabled:
            return
        frac = job.progress
        if self.tty and self._rich is None:
            try:
                from rich.console import Console
                from rich.progress import Progress

                self._rich = Progress(console=Console(file=self.stream))
                self._rich.start()
                self._task = self._rich.add_task(f"{self.label} {job.id}", total=1.0)
            except ImportError:
                self._rich = False
        if self._rich:
            self._rich.update(
                self._task, completed=frac or 0.0, description=f"{self.label} {job.id} {job.state}"
            )
            return
        pct = -1 if frac is None else int(frac * 100)
        counts = f" {job.done}/{job.total}" if job.total else ""
        if self.tty:
            filled = 0 if frac is None else int(frac * 30)
            self.stream.write(
                f"\r{self.label} [{'#' * filled}{'.' * (30 - filled)}] "
                f"{max(pct, 0):3d}%{counts} {job.state:<9}"
            )
            if job.finished:
                self.stream.write("\n")
        elif job.finished or pct >= self._shown + 10 or (pct < 0 and self._shown < 0):
            shown = "?" if pct < 0 else f"{pct}%"
            self.stream.write(f"{self.label} {job.id}: {job.state} {shown}{counts}\n")
            self._shown = max(pct, 0) if not job.finished else 100
        self.stream.flush()

    def close(self) -> None:
        if self._rich:
            self._rich.stop()
