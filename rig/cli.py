"""The ``rig`` console script.

Each subcommand lives in ``rig/commands/<module>.py`` and provides two functions:

    def add_arguments(parser: argparse.ArgumentParser) -> None
    def run(args: argparse.Namespace) -> int

Command modules keep heavy imports (numpy, numba, rerun, mcap) inside ``run`` so that
``rig --help`` and start-up stay fast. Only the module of the chosen command is imported.
User mistakes raise a project error (``rig.errors.RigError``, ``sim.errors.SimError``,
``drivers.errors.DriverError``); ``main`` prints its message on one line and exits 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# name -> (module under rig.commands, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("run", "run an experiment plan (rig run tob: the TOB characteristic)"),
    "sim": ("sim", "run the simulated rig as a node on a bus (e.g. socketcan:vcan0)"),
    "monitor": ("monitor", "live decoded readings and health of every device on a bus"),
    "check": ("check", "self-test a bus: every node present, rates and ranges right"),
    "bus-load": ("bus_load", "expected bus utilisation from the DBC and the configured rates"),
    "record": ("record", "log a bus to MCAP (no plan)"),
    "info": ("info", "summary of a recording"),
    "recover": ("recover", "rebuild a truncated recording"),
    "replay": ("replay", "a recording to the rerun viewer, to an .rrd file, or back onto a bus"),
    "export": ("export", "a recording to candump .log, BLF, ASC, MF4, per-frame MCAP, CSV or Parquet"),
    "analyze": ("analyze", "TOB curves, fits, spectra and the regenerative-effect check"),
    "stability": ("stability", "rightmost characteristic roots and stability charts of the model"),
    "simulate": ("simulate", "time histories of the drill-string model"),
    "sweep": ("sweep", "nonlinear regime maps over an (omega0, v) grid, local or on Dask"),
    "config": ("config", "the configuration folder in use, and a copy of it to edit (config init)"),
}


def _top_parser() -> argparse.ArgumentParser:
    from rig import __version__

    parser = argparse.ArgumentParser(
        prog="rig",
        description="Aberdeen Drill-string Dynamics Experimental Rig: drivers, simulated rig, "
        "recording, the TOB experiment and the drill-string model.",
    )
    parser.add_argument("--version", action="version", version=f"rig {__version__}")
    parser.add_argument("--config-dir", metavar="DIR",
                        help="the folder with rig.yaml, sim.yaml, aberdeen.dbc, models/, "
                        "protocols/, analysis.yaml (default: $RIG_CONFIG, else the checkout's "
                        "config/, else the copy installed with the package); before the command")
    return parser


def _take_config_dir(argv: list[str]) -> tuple[list[str], str | None]:
    """Strip a leading ``--config-dir DIR`` (or ``--config-dir=DIR``) from ``argv``."""
    if argv and argv[0] == "--config-dir":
        if len(argv) < 2:
            return argv, None  # argparse reports the missing value
        return argv[2:], argv[1]
    if argv and argv[0].startswith("--config-dir="):
        return argv[1:], argv[0].split("=", 1)[1]
    return argv, None


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """Build the parser; with ``only`` just that subcommand's module is imported."""
    parser = _top_parser()
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if only is None or name == only:
            try:
                module = importlib.import_module(f"rig.commands.{module_name}")
            except ModuleNotFoundError as err:
                if err.name != f"rig.commands.{module_name}":
                    raise
                p.set_defaults(_missing=name)
                continue
            module.add_arguments(p)
            p.set_defaults(_run=module.run)
    return parser


def _config_dir_problem() -> str | None:
    from rig.config import paths

    return paths.config_dir_problem()


def _project_errors() -> tuple[type[BaseException], ...]:
    from drivers.errors import DriverError
    from rig.errors import RigError
    from sim.errors import SimError

    return (RigError, SimError, DriverError)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    argv, config_dir = _take_config_dir(argv)
    if config_dir is not None:
        import os

        os.environ["RIG_CONFIG"] = config_dir
    problem = _config_dir_problem()
    if problem:
        print(f"rig: error: {problem}", file=sys.stderr)
        return 2
    chosen = argv[0] if argv and argv[0] in COMMANDS else None
    parser = build_parser(only=chosen or "")
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    if getattr(args, "_missing", None):
        print(f"rig {args._missing}: not available in this build", file=sys.stderr)
        return 2
    run = getattr(args, "_run", None)
    if run is None:  # a command group whose subcommand was not given
        parser.parse_args([args.command, "--help"])
        return 2
    try:
        return int(run(args) or 0)
    except KeyboardInterrupt as err:  # Ctrl-C, or SIGTERM/SIGHUP (rig.signals.Terminated)
        from rig.signals import exit_code

        print("rig: interrupted", file=sys.stderr)
        return exit_code(err)
    except BrokenPipeError:  # output piped into `head` and the like
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except _project_errors() as err:
        print(f"rig {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
