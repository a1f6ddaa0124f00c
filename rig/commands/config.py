"""``rig config [--json]``: the configuration folder in use and its files;
``rig config init DIR [--force]``: copy the default configuration into DIR to edit, then use it
with ``rig --config-dir DIR ...`` or ``RIG_CONFIG=DIR``."""

from __future__ import annotations

import argparse
import json
import os
import shutil
from pathlib import Path

from rig.errors import RigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print the folder and files as JSON")
    sub = parser.add_subparsers(dest="config_command", metavar="SUBCOMMAND")
    init = sub.add_parser("init", help="copy the default configuration into DIR to edit",
                          description="Copy the default configuration (rig.yaml, sim.yaml, "
                          "aberdeen.dbc, analysis.yaml, models/, protocols/) into DIR. An existing "
                          "file is never replaced without --force.")
    init.add_argument("dir", help="the folder to create or fill")
    init.add_argument("--force", action="store_true", help="replace files that exist")


def run(args: argparse.Namespace) -> int:
    from rig.config import paths

    if getattr(args, "config_command", None) == "init":
        return _init(Path(args.dir), args.force, paths)
    source = ("$RIG_CONFIG" if os.environ.get(paths.ENV_VAR) else
              "checkout" if paths.CONFIG_DIR == Path(paths.__file__).resolve().parents[2] / "config"
              else "package")
    files = {name: (paths.CONFIG_DIR / name).is_file() for name in paths.CONFIG_FILES}
    if args.json:
        print(json.dumps({"config_dir": str(paths.CONFIG_DIR), "source": source,
                          "files": files}, indent=2))
        return 0
    print(f"config folder {paths.CONFIG_DIR} ({source})")
    for name, present in files.items():
        print(f"  {'ok     ' if present else 'missing'} {name}")
    return 0


def _init(target: Path, force: bool, paths: object) -> int:
    from rig.config.paths import CONFIG_FILES, packaged_config_dir

    source = packaged_config_dir()
    if target.exists() and not target.is_dir():
        raise RigError(f"rig config init {target}: expected a folder, found a file")
    existing = [name for name in CONFIG_FILES if (target / name).exists()]
    if existing and not force:
        raise RigError(f"rig config init {target}: {', '.join(existing)} exist(s); "
                       "expected a new or empty folder (--force replaces them)")
    for name in CONFIG_FILES:
        dest = target / name
        try:
            dest.parent.mkdir(parents=True, exist_ok=True)
            tmp = dest.with_name(f".{dest.name}.tmp-{os.getpid()}")
            shutil.copyfile(source / name, tmp)
            os.replace(tmp, dest)
        except OSError as err:
            raise RigError(f"rig config init {target}: cannot write {dest}: "
                           f"{err.strerror or err}") from None
    print(f"rig config init: copied {len(CONFIG_FILES)} files from {source} to {target}; "
          f"use it with: rig --config-dir {target} ... (or RIG_CONFIG={target})")
    return 0
