"""The output layer: every command that writes a file goes through here.

The contract (DESIGN.md, "Files"):

- an existing file is never replaced unless the caller passes ``force=True`` (``--force``);
- an output that is one of the command's inputs (the same file, by device and inode) is
  refused, with or without ``--force``;
- a finished file (export, recovered recording, .rrd, figures, CSV) is written to a temporary
  sibling (``.NAME.XXXX.tmpSUFFIX`` in the same folder) and renamed into place only when the
  writing succeeded; on failure the temporary file is removed and the old file is untouched;
- a recording being written (:func:`open_locked`) is created in place, so that a killed
  process leaves a file ``rig recover`` can rebuild, and holds an exclusive ``flock`` for its
  whole life: a second writer is refused at once, and so is ``--force`` over it;
- every failure is an :class:`OutputError`: one line naming the file, what was expected and
  what was found.

Checks (:func:`check_output`) are cheap and done before any work, so that a command refuses a
bad output before it has read or computed anything.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO

from rig.errors import RigError

PathLike = str | os.PathLike[str]


class OutputError(RigError, OSError):
    """An output file cannot or must not be written (one line: file, expected, found)."""


def _describe(err: OSError) -> str:
    return err.strerror or type(err).__name__


def _same_file(a: Path, b: Path) -> bool:
    try:
        sa, sb = os.stat(a), os.stat(b)
    except OSError:
        return False
    return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def is_locked(path: PathLike) -> bool:
    """True if another process holds the writer's lock on ``path`` (a recording being written)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return False
    finally:
        os.close(fd)  # closing drops a lock we may have taken
    return False


def _writable_folder(path: Path) -> None:
    """The nearest existing folder of ``path`` must be a folder we may write in."""
    parent = path.parent
    while not parent.exists():
        if parent.parent == parent:
            break
        parent = parent.parent
    if not parent.is_dir():
        raise OutputError(f"{path}: expected a folder at {parent}, found a file")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{path}: expected a writable folder, found {parent} not writable")


def check_output(
    path: PathLike,
    *,
    force: bool = False,
    inputs: Iterable[PathLike] = (),
    folder: bool = False,
) -> Path:
    """Refuse an output before any work: it is an input, it exists (without ``force``), it is
    a recording being written, or its folder cannot be written. Returns the path."""
    out = Path(path)
    if str(path) == "":
        raise OutputError("output: expected a file name, found an empty string")
    for source in inputs:
        if _same_file(out, Path(source)) or (
            not out.exists() and out.resolve() == Path(source).resolve()
        ):
            raise OutputError(f"{out}: expected an output other than the input, found the input")
    if out.exists() or out.is_symlink():
        if folder and not out.is_dir():
            raise OutputError(f"{out}: expected a folder, found a file")
        if not folder and out.is_dir():
            raise OutputError(f"{out}: expected a file, found a folder")
        if is_locked(out):
            raise OutputError(f"{out}: expected a file no one writes, found it locked by a "
                              "recording in progress")
        if not force and not folder:
            raise OutputError(f"{out}: expected a new file, found an existing one "
                              "(give --force to replace it)")
    _writable_folder(out)
    return out


def check_folder_files(folder: PathLike, names: Iterable[str], *, force: bool = False) -> None:
    """Before any work: refuse when ``folder`` already holds one of ``names`` (the files a
    command will write there), unless ``force``."""
    if force:
        return
    for name in names:
        target = Path(folder) / name
        if target.exists() and not target.is_dir():
            raise OutputError(f"{target}: expected a new file, found an existing one "
                              "(give --force to replace it)")


def _make_parent(out: Path) -> None:
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"{out}: cannot create its folder ({_describe(err)})") from err


def _temp_sibling(out: Path, folder: bool = False) -> Path:
    _make_parent(out)
    try:
        if folder:
            return Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp"))
        fd, name = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.",
                                    suffix=f".tmp{out.suffix}")
    except OSError as err:
        raise OutputError(f"{out}: cannot write in {out.parent} ({_describe(err)})") from err
    os.close(fd)
    os.chmod(name, 0o666 & ~_umask())  # mkstemp makes 0600; the final file gets the usual mode
    return Path(name)


def _umask() -> int:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    return 0o022


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _place(tmp: Path, out: Path, force: bool) -> None:
    """Rename the finished ``tmp`` into place; without ``force`` never over an existing file
    (a hard link fails with EEXIST if one appeared meanwhile)."""
    if force:
        os.replace(tmp, out)
        return
    try:
        os.link(tmp, out)
    except FileExistsError:
        raise OutputError(f"{out}: expected a new file, found one created meanwhile "
                          "(give --force to replace it)") from None
    except OSError as err:
        if err.errno not in (errno.EPERM, errno.ENOTSUP, errno.EXDEV, errno.EMLINK):
            raise
        if out.exists():
            raise OutputError(f"{out}: expected a new file, found one created meanwhile "
                              "(give --force to replace it)") from None
        os.rename(tmp, out)
        return
    tmp.unlink()


@contextlib.contextmanager
def atomic_output(
    path: PathLike, *, force: bool = False, inputs: Iterable[PathLike] = ()
) -> Iterator[Path]:
    """Yield a temporary sibling of ``path`` to write; rename it into place on success.

    On any exception the temporary file is removed and ``path`` is left as it was; an
    ``OSError`` of the writing becomes one :class:`OutputError` line naming ``path``.
    """
    out = check_output(path, force=force, inputs=inputs)
    tmp = _temp_sibling(out)
    try:
        yield tmp
        _fsync(tmp)
        _place(tmp, out, force)
    except RigError:
        tmp.unlink(missing_ok=True)
        raise
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise OutputError(f"{out}: writing failed ({_describe(err)}); nothing was written "
                          "there") from err
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_folder(
    path: PathLike, *, force: bool = False, inputs: Iterable[PathLike] = ()
) -> Iterator[Path]:
    """Like :func:`atomic_output` for a folder of files (figures): they are written into a
    temporary sibling folder and moved into ``path`` on success. The folder may exist and hold
    other files; a file of the same name is replaced only with ``force`` (checked for all of
    them before the first is moved)."""
    out = check_output(path, force=force, inputs=inputs, folder=True)
    tmp = _temp_sibling(out, folder=True)
    try:
        yield tmp
        if not out.exists():
            os.rename(tmp, out)
            return
        items = sorted(tmp.rglob("*"))
        if not force:
            clash = [out / i.relative_to(tmp) for i in items if not i.is_dir()]
            clash = [c for c in clash if c.exists()]
            if clash:
                raise OutputError(f"{clash[0]}: expected a new file, found an existing one "
                                  "(give --force to replace it)")
        for item in items:
            target = out / item.relative_to(tmp)
            if item.is_dir():
                target.mkdir(exist_ok=True)
            else:
                os.replace(item, target)
        shutil.rmtree(tmp, ignore_errors=True)
    except RigError:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    except OSError as err:
        shutil.rmtree(tmp, ignore_errors=True)
        raise OutputError(f"{out}: writing failed ({_describe(err)})") from err
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def open_locked(path: PathLike, *, force: bool = False) -> IO[bytes]:
    """Open a recording for writing in place, holding an exclusive ``flock`` on it.

    Without ``force`` the file must not exist (``O_EXCL``: two writers racing to create it
    cannot both win); with ``force`` an existing file is truncated only once the lock is
    held, so a recording in progress is never clobbered. The lock lasts until the file is
    closed.
    """
    out = check_output(path, force=force)
    _make_parent(out)
    flags = os.O_RDWR | os.O_CREAT | (0 if force else os.O_EXCL)
    try:
        fd = os.open(out, flags, 0o666)
    except FileExistsError:
        raise OutputError(f"{out}: expected a new file, found an existing one "
                          "(give --force to replace it)") from None
    except OSError as err:
        raise OutputError(f"{out}: cannot create the recording ({_describe(err)})") from err
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise OutputError(f"{out}: expected a file no one writes, found it locked by another "
                          "recording in progress") from None
    except OSError:
        pass  # a filesystem without flock: the O_EXCL create still guards the common case
    try:
        os.ftruncate(fd, 0)
    except OSError as err:
        os.close(fd)
        raise OutputError(f"{out}: cannot truncate ({_describe(err)})") from err
    return os.fdopen(fd, "wb")
