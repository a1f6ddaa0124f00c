"""``rig analyze PATH [--out DIR] [--json]``: TOB curves and fits, spectra, the
regenerative-effect check, stick-slip and whirl indicators from a recording."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

#: the figures rig analyze writes into its folder (and steps/step_NNN.png)
FIGURES = ("tob_curves.png", "regenerative_index.png", "orbit.png")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", help="a recording (.mcap) from rig run tob, rig record, ...")
    parser.add_argument("--out", metavar="DIR", default=None,
                        help="folder for the figures (default: <recording>.analysis/ beside it)")
    parser.add_argument("--force", action="store_true",
                        help="replace figures of an earlier analysis in the --out folder")
    parser.add_argument("--json", action="store_true",
                        help="print the report as JSON on stdout (no progress bar)")
    parser.add_argument("--config", metavar="FILE", default=None,
                        help="analysis settings (default: config/analysis.yaml)")
    parser.add_argument("--blades", type=int, default=None, metavar="N",
                        help="number of bit blades (default: from the recording's config, "
                             "else 5)")
    parser.add_argument("--no-figures", action="store_true", help="skip all figures")
    parser.add_argument("--no-step-figures", action="store_true",
                        help="skip the per-step time-history and spectrum figures")


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from rig.analysis.report import default_out_dir
    from rig.config.analysis import load_analysis_config
    from rig.errors import ConfigError
    from rig.output import atomic_folder, check_folder_files, check_output

    config = load_analysis_config(args.config)
    if args.no_step_figures:
        config = replace(config, figures=replace(config.figures, steps=False))
    if args.blades is not None and args.blades < 1:
        raise ConfigError("--blades", "blades", "an integer >= 1", args.blades)
    if args.no_figures:
        return _run(args, config, None)
    out = Path(args.out) if args.out is not None else default_out_dir(Path(args.path))
    check_output(out, force=args.force, inputs=(args.path,), folder=True)
    names = [*FIGURES, *(f"steps/step_{i:03d}.png" for i in range(1000))] \
        if config.figures.steps else FIGURES
    check_folder_files(out, names, force=args.force)
    with atomic_folder(out, force=args.force, inputs=(args.path,)) as tmp:
        return _run(args, config, (tmp, out))


def _run(args: argparse.Namespace, config: Any, out: tuple[Path, Path] | None) -> int:
    from rig.analysis.report import analyze_recording, summary_lines

    def finish(report: Any) -> Any:
        if out is not None:  # the figures' final paths, not the temporary folder's
            tmp, final = out
            report.figures = [str(final / Path(p).relative_to(tmp)) for p in report.figures]
        return report

    out_dir = None if out is None else out[0]
    if args.json:
        report = finish(analyze_recording(args.path, out_dir, config, args.blades,
                                          figures=not args.no_figures))
        _print_warnings(args.path, report)
        json.dump(report.to_dict(), sys.stdout, indent=1, allow_nan=False)
        sys.stdout.write("\n")
        return 0
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}"
                  "/{task.total}"), TimeRemainingColumn(), console=Console(stderr=True),
                  transient=True, disable=not sys.stderr.isatty()) as bar:
        tasks: dict[str, Any] = {}

        def progress(phase: str, done: int, total: int) -> None:
            if phase not in tasks:
                tasks[phase] = bar.add_task(phase, total=total)
            bar.update(tasks[phase], completed=done, total=total)

        report = finish(analyze_recording(args.path, out_dir, config, args.blades,
                                          figures=not args.no_figures, progress=progress))
    _print_warnings(args.path, report)
    for line in summary_lines(report):
        print(line)
    return 0


def _print_warnings(path: str, report: Any) -> None:
    """What the analysis took from elsewhere than the recording (a lost attachment), one line
    each on stderr."""
    for warning in report.sources.get("warnings", ()):
        print(f"rig analyze: warning: {path}: {warning}", file=sys.stderr)
