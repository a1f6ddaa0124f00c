"""The vcan guest harness (tools/vcan_guest.py) on the host: initramfs, module order, the run
script and the error paths. One real guest boot where QEMU and a kernel are installed."""

from __future__ import annotations

import gzip
import importlib.util
import lzma
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

PROJECT_DIR = Path(__file__).resolve().parent.parent
HARNESS = PROJECT_DIR / "tools" / "vcan_guest.py"


def _load_harness():
    spec = importlib.util.spec_from_file_location("vcan_guest", HARNESS)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["vcan_guest"] = module
    spec.loader.exec_module(module)
    return module


vg = _load_harness()


def _fake_module_tree(root: Path) -> Path:
    """A /lib/modules/<version> with a modules.dep: c needs b and a, b needs a; d is builtin."""
    modules = root / "lib" / "modules" / "9.9.9-test"
    (modules / "kernel" / "x").mkdir(parents=True)
    for name in ("a", "b", "c_mod", "can-raw"):
        (modules / "kernel" / "x" / f"{name}.ko").write_bytes(name.encode())
    (modules / "modules.dep").write_text(
        "kernel/x/c_mod.ko: kernel/x/b.ko kernel/x/a.ko\n"
        "kernel/x/b.ko: kernel/x/a.ko\n"
        "kernel/x/a.ko:\n"
        "kernel/x/can-raw.ko: kernel/x/a.ko\n"
    )
    (modules / "modules.builtin").write_text("kernel/x/d.ko\n")
    return modules


def test_module_order_puts_dependencies_first_and_skips_builtins(tmp_path: Path) -> None:
    modules = _fake_module_tree(tmp_path)
    order = vg.module_load_order(modules, roots=("c-mod", "d", "can_raw"))
    assert [p.name for p in order] == ["a.ko", "b.ko", "c_mod.ko", "can-raw.ko"]


def test_missing_module_names_it_and_who_needs_it(tmp_path: Path) -> None:
    modules = _fake_module_tree(tmp_path)
    (modules / "modules.dep").write_text("kernel/x/b.ko: kernel/x/zz.ko\n")
    with pytest.raises(vg.HarnessError, match=r"zz \(needed by b\)"):
        vg.module_load_order(modules, roots=("b",))


def test_compressed_modules_are_decompressed(tmp_path: Path) -> None:
    payload = b"\x7fELF" + os.urandom(300)
    (tmp_path / "m.ko.xz").write_bytes(lzma.compress(payload, format=lzma.FORMAT_XZ))
    (tmp_path / "n.ko.gz").write_bytes(gzip.compress(payload))
    assert vg.read_module(tmp_path / "m.ko.xz") == payload
    assert vg.read_module(tmp_path / "n.ko.gz") == payload


@pytest.mark.skipif(shutil.which("cpio") is None, reason="cpio not installed")
def test_cpio_archive_extracts_with_gnu_cpio(tmp_path: Path) -> None:
    archive = vg.CpioWriter()
    archive.directory("bin")
    archive.file("bin/tool", b"#!/bin/sh\necho hi\n", executable=True)
    archive.file("odd", b"x" * 5)  # lengths that need padding
    archive.file("empty", b"")
    image = tmp_path / "a.cpio"
    image.write_bytes(archive.finish())
    out = tmp_path / "out"
    out.mkdir()
    with image.open("rb") as stdin:
        subprocess.run(["cpio", "-idm", "--quiet"], stdin=stdin, cwd=out, check=True)
    assert (out / "bin" / "tool").read_bytes() == b"#!/bin/sh\necho hi\n"
    assert os.access(out / "bin" / "tool", os.X_OK)
    assert (out / "odd").read_bytes() == b"xxxxx"
    assert (out / "empty").read_bytes() == b""


def test_run_script_sets_environment_directory_and_quotes_arguments(tmp_path: Path) -> None:
    env = vg.guest_environment({"PATH": "/usr/bin:/bin", "CI": "true", "HOME": "/root",
                                "SECRET_TOKEN": "x", "RIG_SEED": "3"})
    assert env["VCAN_GUEST"] == "1" and env["CI"] == "true" and env["RIG_SEED"] == "3"
    assert "SECRET_TOKEN" not in env
    if sys.prefix != sys.base_prefix:
        assert env["PATH"].split(":")[0] == str(Path(sys.prefix) / "bin")
    workdir = tmp_path / "it's a dir"
    workdir.mkdir()
    script = vg.write_run_script(tmp_path, ["sh", "-c", 'printf "%s|%s|%s" "$1" "$CI" "$PWD"',
                                            "_", "a b'c"], workdir, env)
    result = subprocess.run(["/bin/sh", str(script)], capture_output=True, text=True,
                            env={}, check=True)
    assert result.stdout == f"a b'c|true|{workdir}"


def test_init_script_loads_the_modules_of_the_initramfs(tmp_path: Path) -> None:
    try:
        kernel = vg.find_kernel()
    except vg.HarnessError as err:
        pytest.skip(f"no guest kernel here: {err}")
    image = vg.build_initramfs(kernel, cache_dir=tmp_path)
    assert vg.build_initramfs(kernel, cache_dir=tmp_path) == image  # cached
    if shutil.which("cpio") is None:
        pytest.skip("cpio not installed")
    out = tmp_path / "root"
    out.mkdir()
    subprocess.run(["cpio", "-idm", "--quiet"], input=gzip.decompress(image.read_bytes()),
                   cwd=out, check=True)
    order = (out / "modules.order").read_text().split()
    for name in order:
        assert (out / "modules" / name).read_bytes()[:4] == b"\x7fELF", name
    names = [n.removesuffix(".ko").replace("-", "_") for n in order]
    for before, after in [("virtio", "virtio_pci"), ("9pnet", "9pnet_virtio"), ("9pnet", "9p"),
                          ("can", "can_raw"), ("can_dev", "vcan")]:
        assert names.index(before) < names.index(after)
    assert os.access(out / "init", os.X_OK) and os.access(out / "bin" / "busybox", os.X_OK)


def test_missing_qemu_is_a_clear_error(monkeypatch: pytest.MonkeyPatch,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(vg, "vcan0_exists", lambda: False)
    monkeypatch.setenv("PATH", "/nonexistent")
    assert vg.main(["--", "true"]) == vg.EXIT_HARNESS
    assert "qemu-system-x86_64 not found" in capsys.readouterr().err


def test_missing_kernel_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                         ) -> None:
    assert vg.main(["--guest", "--kernel", str(tmp_path / "vmlinuz-0"), "--", "true"]) == 125
    err = capsys.readouterr().err
    assert "does not exist" in err or "qemu-system-x86_64 not found" in err


@pytest.mark.slow
def test_guest_boots_with_vcan0_and_returns_the_command_status() -> None:
    if shutil.which("qemu-system-x86_64") is None:
        pytest.skip("QEMU not installed")
    try:
        vg.find_kernel()
    except vg.HarnessError as err:
        pytest.skip(str(err))
    command = 'test -e /sys/class/net/vcan0 && test "$VCAN_GUEST" = 1 && test "$PWD" = "$0" && exit 7'
    result = subprocess.run(
        [sys.executable, str(HARNESS), "--guest", "--timeout", "120", "--", "sh", "-c", command,
         str(PROJECT_DIR)],
        cwd=PROJECT_DIR, capture_output=True, text=True, timeout=180, check=False)
    assert result.returncode == 7, result.stdout[-2000:] + result.stderr[-2000:]
    assert vg.MARK_READY in result.stdout


def test_a_skipped_socketcan_test_fails_under_ci(tmp_path: Path) -> None:
    """With CI=true the guard of tests/socketcan_support.py turns a skipped socketcan test into
    a failure (and leaves it a skip otherwise, and leaves other tests' skips alone)."""
    (tmp_path / "test_guarded.py").write_text(
        "import pytest\n"
        "@pytest.mark.socketcan\n"
        "def test_needs_can():\n    pytest.skip('no can here')\n"
        "def test_other():\n    pytest.skip('unrelated')\n")
    (tmp_path / "pytest.ini").write_text(
        "[pytest]\nmarkers =\n    socketcan: needs vcan0\n")
    command = [sys.executable, "-m", "pytest", "-q", "-p", "tests.socketcan_support",
               "-p", "no:cacheprovider", str(tmp_path / "test_guarded.py")]

    def run(ci: str) -> subprocess.CompletedProcess[str]:
        env = dict(os.environ, CI=ci, PYTHONPATH=str(PROJECT_DIR))
        return subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True,
                              timeout=120, check=False)

    under_ci = run("true")
    assert under_ci.returncode == 1, under_ci.stdout
    assert "1 failed, 1 skipped" in under_ci.stdout
    assert "skipped under CI=true" in under_ci.stdout
    local = run("")
    assert local.returncode == 0 and "2 skipped" in local.stdout, local.stdout
