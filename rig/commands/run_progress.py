"""The progress bar of ``rig run tob`` (rich, on stderr)."""

from __future__ import annotations

from typing import Any


class RichProgress:
    """A progress bar on stderr: current stack and step, steps done, ETA.

    The bar advances by each step's estimated duration (ramp, settle, whole revolutions:
    ``rig.plans.tob.estimate_step_s``), so the ETA weighs a 0.5 rpm step (two minutes of
    averaging) more than a 54 rpm one.
    """

    def __init__(self, cfg: Any, remaining: list[Any], previous: list[Any]) -> None:
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        from rig.plans.tob import estimate_step_s

        self.cfg = cfg
        self.total_steps = len(remaining) + len(previous)
        self.done_steps = len(previous)
        self.n_stacks = len(cfg.stacks)
        self.estimate: dict[str, float] = {}
        last: dict[int, float] = {}
        for step in remaining:
            prev = last.get(step.stack.index, 0.0)
            self.estimate[step.step_id] = estimate_step_s(cfg, step, prev)
            last[step.stack.index] = step.speed_cmd_rpm
        self.progress = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            TextColumn("{task.fields[steps]}"),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            console=Console(stderr=True),
            transient=False,
        )
        self.task = self.progress.add_task(
            "starting", total=max(sum(self.estimate.values()), 1e-9), steps=self._steps_text()
        )
        self.progress.start()
        self.stack_text = ""

    def _steps_text(self) -> str:
        return f"{self.done_steps}/{self.total_steps} steps"

    def stack_changed(self, stack: Any) -> None:
        self.stack_text = (f"stack {stack.index + 1}/{self.n_stacks} "
                           f"({stack.wob_nominal_kN:.2f} kN)")
        self.progress.update(self.task, description=f"{self.stack_text} disk change")

    def step_started(self, step: Any) -> None:
        self.progress.update(
            self.task,
            description=f"{self.stack_text} step {step.step_index + 1}/{self.total_steps} "
            f"{step.speed_cmd_rpm:g} rpm",
        )

    def step_done(self, step: Any, result: Any) -> None:
        self.done_steps += 1
        self.progress.update(self.task, advance=self.estimate.get(step.step_id, 0.0),
                             steps=self._steps_text())

    def close(self) -> None:
        self.progress.stop()
