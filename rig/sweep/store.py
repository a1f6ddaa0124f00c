"""The sweep store: a folder of Parquet parts, one per finished block, and ``sweep.json``.

    STORE/sweep.json                 format, settings (grid, model, duration, dt, ...), version
    STORE/part-00000012.parquet      the points of one block (named by its first point)

A part is written to a hidden temporary file, flushed, and renamed into place, so a part
either exists complete or not at all: a sweep killed at any moment leaves a readable store,
and ``--resume`` computes the points no part holds. A store that exists is not replaced
without ``force`` (the project rule: an existing file is never replaced without --force), and
only a folder that is a sweep store (or empty) is ever cleared.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from rig.sweep.errors import StoreError

FORMAT = "rig-sweep/1"
META = "sweep.json"
PART_PREFIX = "part-"
PART_SUFFIX = ".parquet"
TMP_PREFIX = ".tmp-"


def _pa() -> Any:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ModuleNotFoundError as err:
        raise StoreError("the sweep store needs pyarrow: pip install 'aberdeen-rig[sweep]'") from err
    return pa, pq


def _normalised(settings: Mapping[str, Any]) -> Any:
    return json.loads(json.dumps(settings, allow_nan=False))


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f"{TMP_PREFIX}{path.name}")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


class SweepStore:
    """A sweep store folder. Make one with :meth:`create`, read one with :meth:`open`."""

    def __init__(self, path: Path, meta: dict[str, Any]) -> None:
        self.path = path
        self.meta = meta

    @property
    def settings(self) -> dict[str, Any]:
        return dict(self.meta["settings"])

    # ----------------------------------------------------------------------- opening
    @classmethod
    def open(cls, path: str | Path) -> SweepStore:
        """An existing store (for reading or resuming)."""
        folder = Path(path)
        meta_file = folder / META
        if not meta_file.is_file():
            what = "does not exist" if not folder.exists() else f"has no {META}"
            raise StoreError(f"{folder}: not a sweep store ({what})")
        try:
            meta = json.loads(meta_file.read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            raise StoreError(f"{meta_file}: unreadable ({err})") from err
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            found = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
            raise StoreError(f"{meta_file}: format: expected {FORMAT!r}, found {found!r}")
        return cls(folder, meta)

    @classmethod
    def check(cls, path: str | Path, settings: Mapping[str, Any], *, resume: bool = False,
              force: bool = False) -> None:
        """Raise what :meth:`create` would raise, touching nothing (call it before a long
        start-up, e.g. connecting to a scheduler)."""
        cls._plan(Path(path), _normalised(settings), resume, force)

    @classmethod
    def create(cls, path: str | Path, settings: Mapping[str, Any], *, resume: bool = False,
               force: bool = False, extra: Mapping[str, Any] | None = None) -> SweepStore:
        """A store for a sweep with ``settings``.

        ``resume``: an existing store must have the same settings; its parts are kept (a
        missing store is simply started). Otherwise an existing store (or any other file) is
        refused unless ``force``, which clears a sweep store or an empty folder, or removes a
        plain file; a non-empty folder that is not a sweep store is never cleared.
        """
        folder = Path(path)
        wanted = _normalised(settings)
        plan = cls._plan(folder, wanted, resume, force)
        if plan == "resume":
            store = cls.open(folder)
            store.remove_temporaries()
            return store
        try:
            if plan == "clear":
                cls._clear(folder)
            folder.mkdir(parents=True, exist_ok=True)
            meta = {"format": FORMAT, "settings": wanted, **(dict(extra) if extra else {})}
            _atomic_write_bytes(folder / META, (json.dumps(meta, indent=1) + "\n").encode())
        except OSError as err:
            raise StoreError(f"{folder}: cannot write the store ({err.strerror or err})") from err
        return cls(folder, meta)

    @classmethod
    def _plan(cls, folder: Path, wanted: Any, resume: bool, force: bool) -> str:
        """"resume", "new" or "clear" (an existing store or file that ``force`` replaces)."""
        if resume and (folder / META).is_file():
            stored = _normalised(cls.open(folder).settings)
            if stored != wanted:
                diff = sorted(k for k in set(wanted) | set(stored)
                              if wanted.get(k) != stored.get(k))
                raise StoreError(f"{folder}: --resume: the store was made with other settings "
                                 f"({', '.join(diff)}); use another --out, or --force without "
                                 "--resume to start again")
            return "resume"
        if not (folder.exists() or folder.is_symlink()):
            return "new"
        if folder.is_dir() and not folder.is_symlink():
            if not any(folder.iterdir()):
                return "new"
            if not (folder / META).is_file():
                raise StoreError(f"{folder}: exists and is not a sweep store (no {META}); "
                                 "not replaced, even with --force")
            if not force:
                raise StoreError(f"{folder}: the store exists (--resume continues it, "
                                 "--force replaces it)")
            return "clear"
        if not force:
            raise StoreError(f"{folder}: exists (--force replaces it)")
        return "clear"

    @staticmethod
    def _clear(folder: Path) -> None:
        """Remove a sweep store's own files (or a plain file) at ``folder``."""
        if folder.is_dir() and not folder.is_symlink():
            for entry in folder.iterdir():
                if entry.name == META or entry.name.startswith(TMP_PREFIX) or (
                        entry.name.startswith(PART_PREFIX) and entry.name.endswith(PART_SUFFIX)):
                    entry.unlink()
            return
        folder.unlink()

    # ----------------------------------------------------------------------- parts
    def parts(self) -> list[Path]:
        return sorted(p for p in self.path.glob(f"{PART_PREFIX}*{PART_SUFFIX}") if p.is_file())

    def remove_temporaries(self) -> None:
        for tmp in self.path.glob(f"{TMP_PREFIX}*"):
            tmp.unlink(missing_ok=True)

    def done(self) -> np.ndarray:
        """Sorted point numbers that some part holds."""
        _, pq = _pa()
        found = [pq.read_table(p, columns=["index"]).column("index").to_numpy()
                 for p in self.parts()]
        return np.unique(np.concatenate(found)) if found else np.zeros(0, dtype=np.int64)

    def write_block(self, columns: Mapping[str, np.ndarray]) -> Path:
        """One part with the given columns, atomically (temporary file, then rename)."""
        pa, pq = _pa()
        index = np.asarray(columns["index"])
        if index.size == 0:
            raise ValueError("write_block: an empty block")
        table = pa.table({k: pa.array(list(v) if np.asarray(v).dtype == object else v)
                          for k, v in columns.items()})
        final = self.path / f"{PART_PREFIX}{int(index.min()):08d}{PART_SUFFIX}"
        if final.exists():
            raise StoreError(f"{final}: a part for point {int(index.min())} exists already")
        tmp = self.path / f"{TMP_PREFIX}{final.name}"
        try:
            with open(tmp, "wb") as fh:
                pq.write_table(table, fh, compression="zstd")
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, final)
        except OSError as err:
            tmp.unlink(missing_ok=True)
            raise StoreError(f"{final}: cannot write ({err.strerror or err})") from err
        return final

    def read(self) -> Any:
        """Every stored point as one ``pyarrow.Table`` sorted by point number."""
        pa, pq = _pa()
        parts = self.parts()
        if not parts:
            raise StoreError(f"{self.path}: the store holds no points yet")
        table = pa.concat_tables([pq.read_table(p) for p in parts])
        table = table.sort_by("index")
        index = table.column("index").to_numpy()
        if np.unique(index).size != index.size:
            raise StoreError(f"{self.path}: a point is stored twice")
        return table
