#!/usr/bin/env python3
"""Run a command where a real SocketCAN ``vcan0`` exists.

On a lab PC that already has ``vcan0`` (``sudo ip link add dev vcan0 type vcan && sudo ip link
set up vcan0``) the command runs directly. Elsewhere (the build machines' kernel has no CAN) it
boots a throwaway Linux guest under QEMU with software emulation (TCG): the host's own ``/`` is
shared read-write over 9p, a tiny cached initramfs loads the virtio, 9p and CAN modules, creates
``vcan0``, chroots into the share, changes to the project directory and runs the command with the
caller's virtual environment and environment variables. The guest writes the command's exit
status to a file on the share and powers off. See ``../shared/VCAN.md`` for what was seen to work.

Usage::

    tools/vcan_guest.py [--kernel PATH] [--timeout S] -- CMD [ARG...]

Exit status: the command's own status; 124 when the guest run timed out; 125 when the guest
could not be started or did not boot (QEMU, kernel or modules missing, module load failure...).
"""

from __future__ import annotations

import argparse
import dataclasses
import gzip
import hashlib
import io
import lzma
import os
import re
import shlex
import shutil
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Iterable, Sequence
from pathlib import Path

PROJECT_DIR = Path(__file__).resolve().parent.parent
CACHE_DIR = PROJECT_DIR / ".cache" / "vcan"

EXIT_TIMEOUT = 124
EXIT_HARNESS = 125

#: Modules the guest needs (their dependencies from ``modules.dep`` are added in front).
#: Same set as ``VCAN.md`` plus ``can-bcm`` (python-can's socketcan ``send_periodic`` uses it).
ROOT_MODULES = (
    "virtio_pci",
    "9pnet_virtio",
    "9p",
    "can-raw",
    "can-bcm",
    "vcan",
)
#: The load order recorded in VCAN.md, used when ``modules.dep`` is missing.
FALLBACK_ORDER = (
    "virtio_ring", "virtio", "virtio_pci_modern_dev", "virtio_pci_legacy_dev", "virtio_pci",
    "netfs", "fscache", "9pnet", "9pnet_virtio", "9p", "can", "can-raw", "can-bcm", "can-dev",
    "vcan",
)

#: Guest console markers (printed by /init) the harness watches for.
MARK_READY = "vcan-guest: ready"
MARK_FAILED = "vcan-guest: FAILED:"
MARK_EXIT = "vcan-guest: exit "

#: Host environment variables handed to the command in the guest (plus ``RIG_*``, ``VCAN_*``,
#: ``PYTEST_*``, ``GITHUB_*``, ``CI_*``, ``NUMBA_*``).
PASSED_ENV = (
    "PATH", "HOME", "USER", "LOGNAME", "CI", "LANG", "LC_ALL", "LC_CTYPE", "TZ", "TERM",
    "VIRTUAL_ENV", "PYTHONPATH", "PYTHONHASHSEED", "PYTHONDONTWRITEBYTECODE", "TMPDIR",
    "HYPOTHESIS_PROFILE", "MPLBACKEND", "COLUMNS",
)
PASSED_ENV_PREFIXES = ("RIG_", "VCAN_", "PYTEST_", "GITHUB_", "CI_", "NUMBA_")

INIT_SCRIPT = r"""#!/bin/busybox sh
# /init of the vcan guest (written by tools/vcan_guest.py).
/bin/busybox --install -s /bin
export PATH=/bin
fail() { echo "vcan-guest: FAILED: $*"; sync; poweroff -f; sleep 5; }
mount -t proc proc /proc || fail "mount /proc"
mount -t sysfs sys /sys || fail "mount /sys"
mount -t devtmpfs dev /dev || fail "mount /dev"
for m in $(cat /modules.order); do
  insmod "/modules/$m" || fail "insmod $m"
done
mkdir -p /host
mount -t 9p -o trans=virtio,version=9p2000.L,msize=262144,cache=loose hostroot /host \
  || fail "mount of the 9p share hostroot on /host"
ip link set lo up
ip link add dev vcan0 type vcan || fail "ip link add dev vcan0 type vcan"
ip link set up vcan0 || fail "ip link set up vcan0"
for d in proc sys dev; do mount --bind "/$d" "/host/$d" || fail "bind mount /host/$d"; done
mkdir -p /host/dev/shm /host/dev/pts
mount -t tmpfs -o mode=1777 shm /host/dev/shm || fail "mount /host/dev/shm"
mount -t devpts devpts /host/dev/pts
run=$(sed -n 's/.*vcanrun=\([^ ]*\).*/\1/p' /proc/cmdline)
[ -n "$run" ] || fail "no vcanrun= on the kernel command line"
echo "vcan-guest: ready (kernel $(uname -r), $(nproc) cpu)"
chroot /host /bin/sh "$run"
rc=$?
echo "$rc" > "/host${run%/*}/status"
sync
echo "vcan-guest: exit $rc"
poweroff -f
sleep 5
"""


class HarnessError(RuntimeError):
    """The guest could not be prepared or started; the message says what is missing."""


@dataclasses.dataclass(frozen=True)
class GuestKernel:
    """A bootable kernel image and the module tree that belongs to it."""

    image: Path
    version: str
    modules_dir: Path


# --------------------------------------------------------------------------------------------
# Host side checks


def vcan0_exists() -> bool:
    """True when this machine already has a ``vcan0`` interface (a lab PC, or inside the guest)."""
    if Path("/sys/class/net/vcan0").exists():
        return True
    ip = shutil.which("ip")
    if ip is None:
        return False
    result = subprocess.run([ip, "link", "show", "vcan0"], capture_output=True, check=False)
    return result.returncode == 0


def find_qemu() -> str:
    """Path of ``qemu-system-x86_64``, or a HarnessError naming the package to install."""
    qemu = shutil.which("qemu-system-x86_64")
    if qemu is None:
        raise HarnessError(
            "qemu-system-x86_64 not found: no vcan0 here and no QEMU to boot a guest with one "
            "(install it: apt-get install qemu-system-x86 linux-image-amd64 busybox-static)"
        )
    return qemu


def find_busybox() -> Path:
    """A statically linked busybox for the initramfs."""
    for candidate in ("/bin/busybox", "/usr/bin/busybox"):
        path = Path(candidate)
        if path.is_file():
            return path
    raise HarnessError("busybox not found (install it: apt-get install busybox-static)")


def _kernel_version_of(image: Path) -> str:
    name = image.name
    for prefix in ("vmlinuz-", "vmlinux-", "bzImage-"):
        if name.startswith(prefix):
            return name[len(prefix):]
    raise HarnessError(
        f"cannot tell the kernel version of {image}: expected a name like vmlinuz-<version> "
        "with its modules in /lib/modules/<version>"
    )


def _find_module(modules_dir: Path, name: str) -> Path | None:
    for path in (modules_dir / "kernel").rglob(f"{name}.ko*"):
        if re.fullmatch(re.escape(name) + r"\.ko(\.xz|\.gz|\.zst)?", path.name):
            return path
    return None


def find_kernel(explicit: str | None = None) -> GuestKernel:
    """The kernel to boot: ``explicit`` (or ``$VCAN_KERNEL``), else the newest /boot/vmlinuz-*
    whose module tree has ``vcan``."""
    wanted = explicit or os.environ.get("VCAN_KERNEL")
    if wanted:
        image = Path(wanted)
        if not image.is_file():
            raise HarnessError(f"kernel image {image} (--kernel) does not exist")
        version = _kernel_version_of(image)
        modules_dir = Path("/lib/modules") / version
        if not modules_dir.is_dir():
            raise HarnessError(f"kernel {image}: its modules {modules_dir} are not installed")
        return GuestKernel(image, version, modules_dir)
    images = sorted(Path("/boot").glob("vmlinuz-*"), key=lambda p: p.stat().st_mtime, reverse=True)
    for image in images:
        version = _kernel_version_of(image)
        modules_dir = Path("/lib/modules") / version
        if (modules_dir.is_dir() and _find_module(modules_dir, "vcan") is not None
                and os.access(image, os.R_OK)):
            return GuestKernel(image, version, modules_dir)
    raise HarnessError(
        "no guest kernel: need /boot/vmlinuz-<version> with vcan in /lib/modules/<version> "
        f"(found {[str(p) for p in images] or 'no /boot/vmlinuz-*'}; "
        "install it: apt-get install linux-image-amd64)"
    )


# --------------------------------------------------------------------------------------------
# Initramfs


def module_load_order(modules_dir: Path, roots: Sequence[str] = ROOT_MODULES) -> list[Path]:
    """Module files for ``roots`` and their dependencies, dependencies first.

    Modules built into the kernel (``modules.builtin``) are skipped."""
    builtin: set[str] = set()
    builtin_file = modules_dir / "modules.builtin"
    if builtin_file.is_file():
        builtin = {_module_name(line) for line in builtin_file.read_text().split()}
    dep_file = modules_dir / "modules.dep"
    deps: dict[str, list[str]] = {}
    paths: dict[str, Path] = {}
    if dep_file.is_file():
        for line in dep_file.read_text().splitlines():
            target, _, rest = line.partition(":")
            name = _module_name(target)
            paths[name] = modules_dir / target
            deps[name] = [_module_name(d) for d in rest.split()]
    else:
        for name in FALLBACK_ORDER:
            found = _find_module(modules_dir, name)
            if found is not None:
                paths[name] = found
        ordered = [n for n in FALLBACK_ORDER if n in paths or n in builtin]
        deps = {n: ordered[:i] for i, n in enumerate(ordered)}
    order: list[str] = []

    def visit(name: str, trail: tuple[str, ...]) -> None:
        if name in order or name in builtin:
            return
        if name not in paths:
            raise HarnessError(
                f"kernel module {name} (needed by {' <- '.join(trail) or 'the guest'}) "
                f"is not in {modules_dir}"
            )
        for dep in deps.get(name, []):
            visit(dep, trail + (name,))
        order.append(name)

    for root in roots:
        visit(_module_name(root), ())
    return [paths[name] for name in order]


def _module_name(path: str) -> str:
    base = path.rsplit("/", 1)[-1]
    base = re.sub(r"\.ko(\.xz|\.gz|\.zst)?$", "", base)
    return base.replace("-", "_")  # the kernel treats - and _ in module names alike


def read_module(path: Path) -> bytes:
    """A module's bytes, decompressed (busybox insmod cannot load .ko.xz/.gz/.zst)."""
    data = path.read_bytes()
    if path.name.endswith(".xz"):
        return lzma.decompress(data)
    if path.name.endswith(".gz"):
        return gzip.decompress(data)
    if path.name.endswith(".zst"):
        try:
            import zstandard
        except ImportError as err:
            raise HarnessError(f"{path} is zstd-compressed; install zstandard") from err
        return zstandard.ZstdDecompressor().decompressobj().decompress(data)
    return data


class CpioWriter:
    """Writes a ``newc`` cpio archive (the initramfs format) into a byte buffer."""

    def __init__(self) -> None:
        self._out = io.BytesIO()
        self._ino = 1

    def _entry(self, name: str, mode: int, data: bytes = b"") -> None:
        encoded = name.encode() + b"\0"
        fields = [self._ino, mode, 0, 0, 1, 0, len(data), 0, 0, 0, 0, len(encoded), 0]
        header = b"070701" + b"".join(b"%08X" % f for f in fields)
        self._out.write(header + encoded)
        self._out.write(b"\0" * (-(len(header) + len(encoded)) % 4))
        self._out.write(data)
        self._out.write(b"\0" * (-len(data) % 4))
        self._ino += 1

    def directory(self, name: str) -> None:
        self._entry(name, 0o040755)

    def file(self, name: str, data: bytes, executable: bool = False) -> None:
        self._entry(name, 0o100755 if executable else 0o100644, data)

    def finish(self) -> bytes:
        self._entry("TRAILER!!!", 0)
        return self._out.getvalue()


def build_initramfs(kernel: GuestKernel, cache_dir: Path = CACHE_DIR) -> Path:
    """The guest's initramfs for ``kernel``, built once and cached (keyed by the kernel version,
    the module files, busybox and the init script)."""
    busybox = find_busybox()
    modules = module_load_order(kernel.modules_dir)
    key = hashlib.sha256()
    key.update(INIT_SCRIPT.encode())
    for path in (busybox, *modules):
        stat = path.stat()
        key.update(f"{path}:{stat.st_size}:{stat.st_mtime_ns}\n".encode())
    target = cache_dir / f"initramfs-{kernel.version}-{key.hexdigest()[:12]}.cpio.gz"
    if target.is_file():
        return target
    archive = CpioWriter()
    for directory in ("bin", "dev", "proc", "sys", "host", "modules"):
        archive.directory(directory)
    archive.file("bin/busybox", busybox.read_bytes(), executable=True)
    archive.file("init", INIT_SCRIPT.encode(), executable=True)
    names = []
    for path in modules:
        name = re.sub(r"\.(xz|gz|zst)$", "", path.name)
        archive.file(f"modules/{name}", read_module(path))
        names.append(name)
    archive.file("modules.order", ("\n".join(names) + "\n").encode())
    cache_dir.mkdir(parents=True, exist_ok=True)
    for stale in cache_dir.glob(f"initramfs-{kernel.version}-*.cpio.gz"):
        stale.unlink(missing_ok=True)
    partial = target.with_suffix(f".tmp{os.getpid()}")
    partial.write_bytes(gzip.compress(archive.finish(), compresslevel=6))
    partial.replace(target)
    return target


# --------------------------------------------------------------------------------------------
# The command run in the guest


def guest_environment(environ: dict[str, str] | None = None) -> dict[str, str]:
    """The environment the command gets in the guest: the caller's (selected names), with the
    interpreter's virtual environment first on PATH and ``VCAN_GUEST=1``."""
    environ = dict(os.environ if environ is None else environ)
    env = {
        name: value
        for name, value in environ.items()
        if name in PASSED_ENV or name.startswith(PASSED_ENV_PREFIXES)
    }
    venv = Path(sys.prefix)
    if sys.prefix != sys.base_prefix:
        env.setdefault("VIRTUAL_ENV", str(venv))
    venv_bin = str(Path(env["VIRTUAL_ENV"]) / "bin") if "VIRTUAL_ENV" in env else None
    path = env.get("PATH", "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin")
    if venv_bin and venv_bin not in path.split(":"):
        path = f"{venv_bin}:{path}"
    env["PATH"] = path
    env.setdefault("HOME", "/root")
    env.setdefault("TERM", "dumb")
    env["PYTHONUNBUFFERED"] = "1"
    env["VCAN_GUEST"] = "1"
    return env


def write_run_script(run_dir: Path, command: Sequence[str], cwd: Path, env: dict[str, str]) -> Path:
    """The shell script /init runs in the chroot: set the environment, cd, exec the command."""
    lines = ["#!/bin/sh", "# written by tools/vcan_guest.py"]
    lines += [f"export {name}={shlex.quote(value)}" for name, value in sorted(env.items())]
    lines.append(f"cd {shlex.quote(str(cwd))} || exit 125")
    lines.append("exec " + " ".join(shlex.quote(arg) for arg in command))
    script = run_dir / "cmd.sh"
    script.write_text("\n".join(lines) + "\n")
    return script


# --------------------------------------------------------------------------------------------
# Booting


@dataclasses.dataclass
class GuestRun:
    """What happened in one guest run."""

    exit_status: int
    booted: bool
    boot_s: float
    wall_s: float
    message: str = ""


def qemu_command(qemu: str, kernel: GuestKernel, initramfs: Path, run_script: Path,
                 memory_mb: int, cpus: int, accel: str) -> list[str]:
    """The QEMU command line of the guest."""
    append = f"console=ttyS0 quiet panic=-1 vcanrun={run_script}"
    return [
        qemu, "-accel", accel, "-cpu", "qemu64,+ssse3,+sse4.1,+sse4.2,+popcnt", "-smp", str(cpus), "-m", str(memory_mb),
        "-nographic", "-no-reboot", "-nic", "none",
        "-kernel", str(kernel.image), "-initrd", str(initramfs), "-append", append,
        "-virtfs", ("local,path=/,mount_tag=hostroot,security_model=passthrough,id=hr,"
                    "multidevs=remap"),
    ]


_TERMINAL_ESCAPES = re.compile(r"\x1b(\[[0-9;?]*[A-Za-z]|c)")


def _pump(stream: io.BufferedReader, lines: deque[str], sink: Iterable[str] | None) -> None:
    """Copy the guest console to our stdout line by line, keeping the tail for messages."""
    for raw in iter(stream.readline, b""):
        line = _TERMINAL_ESCAPES.sub("", raw.decode("utf-8", "replace").replace("\r", ""))
        lines.append(line)
        sys.stdout.write(line)
        sys.stdout.flush()
    if lines and not lines[-1].endswith("\n"):
        sys.stdout.write("\n")
        sys.stdout.flush()


def _seen(lines: deque[str], marker: str) -> bool:
    return any(marker in line for line in list(lines))


def run_in_guest(command: Sequence[str], kernel_path: str | None = None, timeout_s: float = 600,
                 boot_timeout_s: float = 180, memory_mb: int = 2048, cpus: int = 2,
                 accel: str = "tcg", cwd: Path | None = None) -> GuestRun:
    """Boot the guest, run ``command`` in it, return its exit status and timings."""
    qemu = find_qemu()
    kernel = find_kernel(kernel_path)
    initramfs = build_initramfs(kernel)
    cwd = Path.cwd() if cwd is None else cwd
    run_dir = CACHE_DIR / "runs" / f"{os.getpid()}-{int(time.time())}"
    if " " in str(run_dir):
        raise HarnessError(f"the project path {PROJECT_DIR} contains a space; the guest "
                           "kernel command line cannot carry it")
    run_dir.mkdir(parents=True, exist_ok=True)
    status_file = run_dir / "status"
    script = write_run_script(run_dir, command, cwd, guest_environment())
    argv = qemu_command(qemu, kernel, initramfs, script, memory_mb, cpus, accel)
    tail: deque[str] = deque(maxlen=40)
    start = time.monotonic()
    proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    assert proc.stdout is not None
    reader = threading.Thread(target=_pump, args=(proc.stdout, tail, None), daemon=True)
    reader.start()
    boot_s = 0.0
    message = ""
    timed_out = False
    try:
        while proc.poll() is None:
            time.sleep(0.2)
            elapsed = time.monotonic() - start
            if not boot_s and _seen(tail, MARK_READY):
                boot_s = elapsed
            limit = timeout_s if boot_s else min(timeout_s, boot_timeout_s)
            if elapsed > limit:
                timed_out = True
                message = (f"guest command timed out after {timeout_s:.0f} s" if boot_s else
                           f"guest did not boot within {limit:.0f} s (no '{MARK_READY}')")
                proc.kill()
                break
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    reader.join(timeout=5)
    wall_s = time.monotonic() - start
    booted = bool(boot_s) or _seen(tail, MARK_READY)
    failed = [line[line.index(MARK_FAILED):].strip() for line in list(tail) if MARK_FAILED in line]
    try:
        if status_file.is_file():
            status = int(status_file.read_text().strip() or EXIT_HARNESS)
        elif timed_out:
            status = EXIT_TIMEOUT
        else:
            status = EXIT_HARNESS
            if failed:
                message = f"guest did not boot: {failed[-1]}"
            elif proc.returncode != 0:
                message = f"QEMU exited with status {proc.returncode} before the command ended"
            elif booted:
                message = "guest powered off without writing the command's exit status"
            else:
                message = "guest did not boot (kernel output above)"
    finally:
        shutil.rmtree(run_dir, ignore_errors=True)
    return GuestRun(status, booted, boot_s, wall_s, message)


def run_directly(command: Sequence[str]) -> int:
    """Run ``command`` here (vcan0 exists): its exit status."""
    try:
        return subprocess.run(list(command), check=False).returncode
    except FileNotFoundError as err:
        print(f"vcan_guest: {err}", file=sys.stderr)
        return 127


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="tools/vcan_guest.py",
        description="Run CMD where a SocketCAN vcan0 exists: directly if this machine has one, "
                    "else inside a QEMU guest (TCG) that shares / over 9p and creates vcan0.",
    )
    parser.add_argument("--kernel", help="guest kernel image (default: newest /boot/vmlinuz-* "
                        "with vcan; or $VCAN_KERNEL)")
    parser.add_argument("--timeout", type=float, default=600.0,
                        help="seconds for the whole guest run (default 600)")
    parser.add_argument("--boot-timeout", type=float, default=180.0,
                        help="seconds for the guest to boot (default 180)")
    parser.add_argument("--memory", type=int, default=2048, help="guest memory MiB (2048)")
    parser.add_argument("--cpus", type=int, default=2, help="guest CPUs (2)")
    parser.add_argument("--accel", default="tcg", help="QEMU accelerator (tcg; kvm hung here)")
    parser.add_argument("--guest", action="store_true",
                        help="use the guest even where vcan0 exists")
    parser.add_argument("--build-only", action="store_true",
                        help="only build (or find) the cached initramfs and print its path")
    parser.add_argument("command", nargs=argparse.REMAINDER, help="-- CMD [ARG...]")
    args = parser.parse_args(argv)
    if args.command and args.command[0] == "--":
        args.command = args.command[1:]
    if not args.command and not args.build_only:
        parser.error("no command given (tools/vcan_guest.py -- CMD...)")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        if args.build_only:
            print(build_initramfs(find_kernel(args.kernel)))
            return 0
        if vcan0_exists() and not args.guest:
            print("vcan_guest: vcan0 exists here, running the command directly", file=sys.stderr)
            return run_directly(args.command)
        run = run_in_guest(args.command, args.kernel, args.timeout, args.boot_timeout,
                           args.memory, args.cpus, args.accel)
    except HarnessError as err:
        print(f"vcan_guest: error: {err}", file=sys.stderr)
        return EXIT_HARNESS
    if run.message:
        print(f"vcan_guest: error: {run.message}", file=sys.stderr)
    print(f"vcan_guest: exit status {run.exit_status}, boot {run.boot_s:.1f} s, "
          f"guest wall time {run.wall_s:.1f} s", file=sys.stderr)
    return run.exit_status


if __name__ == "__main__":
    sys.exit(main())
