"""What the commands show on a terminal: the campaign's progress (used by ``bendlab campaign run`` and the demo).

rich is imported when a reporter is made, not when this module is.
"""

from __future__ import annotations

import math


class RichReporter:
    """The campaign's progress bar (sample, count, ETA, live phase, last result) and one line per test."""

    def __init__(self, console):
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        self.console = console
        self.progress = Progress(TextColumn("[bold]{task.fields[sample]}"), BarColumn(bar_width=16),
                                 MofNCompleteColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                                 TextColumn("{task.fields[phase]}"), TextColumn("[dim]last {task.fields[last]}"),
                                 console=console)
        self.task = None

    def started(self, *, total: int, done: int) -> None:
        self.progress.start()
        self.task = self.progress.add_task("campaign", total=total, completed=done, sample="-", phase="",
                                           last="-")
        if done:
            self.console.print(f"resuming: {done} of {total} samples already done")

    def sample_started(self, sample, attempt: int) -> None:
        self.progress.update(self.task, sample=sample.sample_id + (f".{attempt}" if attempt > 1 else ""))

    def phase(self, phase: str, force_n: float, position_mm: float) -> None:
        self.progress.update(self.task, phase=f"{phase[:8]} {force_n:.3f} N")

    def sample_finished(self, entry, *, done: bool) -> None:
        spec = f"D {entry.diameter_mm:g} t {entry.thickness_mm:g} mm"
        if entry.status == "ok":
            last = f"{entry.sample_id} M={entry.metric_per_mm:.5f}"
            self.console.print(f"{entry.test_id:8s} ok      {spec:18s} M = {entry.metric_per_mm:.6f} 1/mm  "
                               f"phi = {math.degrees(entry.phi_rad):5.1f} deg  δ = "
                               f"{entry.deflection_mm:6.2f} mm", highlight=False)
        else:
            last = f"{entry.sample_id} {entry.status}"
            self.console.print(f"[yellow]{entry.test_id:8s} {entry.status:7s}[/yellow] {spec:18s} {entry.reason}",
                               highlight=False)
        self.progress.update(self.task, advance=1 if done else 0, last=last, phase="")

    def close(self) -> None:
        self.progress.stop()


class dataset_warnings_collected:
    """Collect the dataset layer's logged warnings (a damaged file left out, ``campaign.json`` read from the
    index's copy) as text, for a command or report to say once in its own words, instead of letting them
    reach the console as log records."""

    def __enter__(self) -> list[str]:
        import logging

        self.notes: list[str] = []
        notes = self.notes

        class _Collect(logging.Handler):
            def emit(self, record):
                notes.append(record.getMessage())

        self.handler = _Collect(logging.WARNING)
        self.logger = logging.getLogger("dataset")
        self.logger.addHandler(self.handler)
        self.propagate, self.logger.propagate = self.logger.propagate, False
        return notes

    def __exit__(self, *exc) -> None:
        self.logger.removeHandler(self.handler)
        self.logger.propagate = self.propagate
