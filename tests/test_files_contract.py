"""The file contract of issue 13, one test per case: no command replaces an existing file
without --force, none writes over its input, bad flags are refused before any file is opened,
a second writer is refused at once. Each test checks the pre-existing file is byte-identical
afterwards, and that errors are one line, exit 2."""

from __future__ import annotations

import fcntl
import json
import os
from pathlib import Path

import pytest

from rig.errors import RigError
from rig.output import atomic_folder, atomic_output, check_output, open_locked
from tests.files_support import cli, digest, make_recording

QUICK_PROTOCOL = Path(__file__).resolve().parent.parent / "config" / "protocols" / "tob-quick.yaml"


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_recording(tmp_path_factory.mktemp("contract") / "rec.mcap")


@pytest.fixture
def existing(tmp_path: Path) -> Path:
    path = tmp_path / "precious.bin"
    path.write_bytes(b"precious data\n" * 100)
    return path


def one_error_line(result, *words: str) -> None:
    assert result.rc == 2, (result.rc, result.out, result.err)
    lines = result.err.strip().splitlines()
    assert len(lines) == 1, result.err
    assert "Traceback" not in result.err
    for word in words:
        assert word in lines[0], (word, lines[0])


def same(path: Path, before: str) -> None:
    assert digest(path) == before, f"{path} was changed"


# -- the output layer ------------------------------------------------------------------------
def test_atomic_output_keeps_the_old_file_on_failure(existing: Path) -> None:
    before = digest(existing)
    with pytest.raises(ValueError), atomic_output(existing, force=True) as tmp:
        tmp.write_text("half")
        raise ValueError("boom")
    same(existing, before)
    assert [p.name for p in existing.parent.iterdir()] == [existing.name]  # no temp left


def test_atomic_output_refuses_existing_and_input(existing: Path, tmp_path: Path) -> None:
    before = digest(existing)
    with pytest.raises(RigError, match="--force"), atomic_output(existing):
        pass
    link = tmp_path / "hard.link"
    os.link(existing, link)
    with pytest.raises(RigError, match="the input"):
        check_output(link, force=True, inputs=[existing])
    same(existing, before)


def test_atomic_output_file_mode_follows_umask(tmp_path: Path) -> None:
    with atomic_output(tmp_path / "new.txt") as tmp:
        tmp.write_text("x")
    mode = (tmp_path / "new.txt").stat().st_mode & 0o777
    assert mode & 0o044, oct(mode)  # not mkstemp's 0600


def test_atomic_folder_moves_all_or_nothing(tmp_path: Path) -> None:
    out = tmp_path / "figs"
    out.mkdir()
    (out / "a.png").write_bytes(b"old")
    with pytest.raises(RigError, match="--force"), atomic_folder(out) as tmp:
        (tmp / "a.png").write_bytes(b"new")
        (tmp / "b.png").write_bytes(b"new")
    assert (out / "a.png").read_bytes() == b"old" and not (out / "b.png").exists()


def test_open_locked_second_writer_refused(tmp_path: Path) -> None:
    path = tmp_path / "live.mcap"
    first = open_locked(path)
    first.write(b"first writer")
    first.flush()
    try:
        with pytest.raises(RigError, match="locked"):
            open_locked(path)
        with pytest.raises(RigError, match="locked"):
            open_locked(path, force=True)
        with pytest.raises(BlockingIOError):
            fcntl.flock(os.open(path, os.O_RDONLY), fcntl.LOCK_EX | fcntl.LOCK_NB)
    finally:
        first.close()
    assert path.read_bytes() == b"first writer"


# -- rig record ------------------------------------------------------------------------------
def test_record_refuses_existing_out(existing: Path) -> None:
    before = digest(existing)
    one_error_line(cli(["record", "--bus", "sim", "--duration", "0.2", "--out", existing]),
                   str(existing), "--force")
    same(existing, before)


@pytest.mark.parametrize("value", ["nan", "inf", "1e400", "-1", "0", "abc"])
def test_record_bad_duration_before_any_file(existing: Path, value: str) -> None:
    before = digest(existing)
    one_error_line(cli(["record", "--bus", "sim", "--duration", value, "--out", existing,
                        "--force"]), "--duration")
    same(existing, before)


def test_record_force_and_json(existing: Path) -> None:
    result = cli(["record", "--bus", "sim", "--duration", "0.2", "--out", existing, "--force",
                  "--json"])
    assert result.rc == 0, result.err
    summary = json.loads(result.out)
    assert summary["frames"] > 0 and summary["path"] == str(existing)


def test_record_unwritable_folder(tmp_path: Path) -> None:
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        if os.access(folder, os.W_OK):  # root ignores modes: use a file as the "folder"
            folder.chmod(0o700)
            folder.rmdir()
            folder.write_text("not a folder")
        one_error_line(cli(["record", "--bus", "sim", "--duration", "0.2", "--out",
                            folder / "x.mcap"]), "x.mcap")
    finally:
        if folder.is_dir():
            folder.chmod(0o700)


def test_record_second_writer_refused_at_once(tmp_path: Path) -> None:
    path = tmp_path / "busy.mcap"
    holder = open_locked(path)  # a recording in progress (the lock is what a recorder holds)
    holder.write(b"in progress")
    holder.flush()
    try:
        one_error_line(cli(["record", "--bus", "sim", "--duration", "0.2", "--out", path,
                            "--force"]), "locked")
    finally:
        holder.close()
    assert path.read_bytes() == b"in progress"


# -- rig export ------------------------------------------------------------------------------
def test_export_onto_its_input(recording: Path, tmp_path: Path) -> None:
    before = digest(recording)
    one_error_line(cli(["export", recording, "--format", "candump", "-o", recording]))
    alias = tmp_path / "alias.log"
    os.link(recording, alias)
    one_error_line(cli(["export", recording, "--format", "candump", "-o", alias, "--force"]),
                   "the input")
    same(recording, before)


def test_export_refuses_existing(recording: Path, tmp_path: Path) -> None:
    out = tmp_path / "x.log"
    out.write_text("keep me\n")
    before = digest(out)
    one_error_line(cli(["export", recording, "--format", "candump", "-o", out]), "--force")
    same(out, before)
    assert cli(["export", recording, "--format", "candump", "-o", out, "--force"]).rc == 0
    assert digest(out) != before


@pytest.mark.parametrize("flags", [["--from", "nan"], ["--from", "2", "--to", "1"],
                                   ["--to", "inf"], ["--from", "-1"]])
def test_export_bad_window(recording: Path, tmp_path: Path, flags: list[str]) -> None:
    out = tmp_path / "x.log"
    out.write_text("keep me\n")
    before = digest(out)
    one_error_line(cli(["export", recording, "--format", "candump", "-o", out, "--force",
                        *flags]))
    same(out, before)


def test_export_suffix_must_match_format(recording: Path, tmp_path: Path) -> None:
    one_error_line(cli(["export", recording, "--format", "blf", "-o", tmp_path / "x.asc"]),
                   ".blf")
    assert not (tmp_path / "x.asc").exists()


def test_export_bad_input_leaves_output(existing: Path, tmp_path: Path) -> None:
    out = tmp_path / "x.csv"
    out.write_text("keep me\n")
    before = digest(out)
    one_error_line(cli(["export", existing, "--format", "csv", "-o", out, "--force"]),
                   str(existing))
    same(out, before)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["precious.bin", "x.csv"]


def test_export_marks_host_frames_tx_and_absolute_times(recording: Path, tmp_path: Path) -> None:
    out = tmp_path / "x.log"
    result = cli(["export", recording, "--format", "candump", "-o", out, "--time", "absolute",
                  "--json"])
    assert result.rc == 0, result.err
    assert json.loads(result.out)["frames"] > 0
    lines = out.read_text().splitlines()
    cmd = [ln for ln in lines if " 080#" in ln]
    other = [ln for ln in lines if " 081#" in ln]
    assert cmd and all(ln.endswith(" T") for ln in cmd)
    assert other and all(ln.endswith(" R") for ln in other)
    first = float(lines[0].split()[0].strip("()"))
    assert first > 1.6e9  # epoch seconds, not the simulated clock
    asc = tmp_path / "x.asc"
    assert cli(["export", recording, "--format", "asc", "-o", asc]).rc == 0
    text = asc.read_text()
    assert any(" 80 " in ln and " Tx " in ln for ln in text.splitlines())


# -- rig replay ------------------------------------------------------------------------------
def test_replay_rrd_onto_input_and_existing(recording: Path, tmp_path: Path) -> None:
    before = digest(recording)
    one_error_line(cli(["replay", recording, "--rrd", recording]), ".rrd")
    same(recording, before)
    rrd = tmp_path / "old.rrd"
    rrd.write_bytes(b"old view")
    one_error_line(cli(["replay", recording, "--rrd", rrd]), "--force")
    assert rrd.read_bytes() == b"old view"


def test_replay_bad_input_keeps_existing_rrd(existing: Path, tmp_path: Path) -> None:
    rrd = tmp_path / "old.rrd"
    rrd.write_bytes(b"old view")
    one_error_line(cli(["replay", existing, "--rrd", rrd, "--force"]), str(existing))
    assert rrd.read_bytes() == b"old view"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.rrd", "precious.bin"]


@pytest.mark.parametrize("flags", [["--from", "nan"], ["--from", "3", "--to", "1"],
                                   ["--speed", "0"], ["--speed", "nan"], ["--rate", "-1"]])
def test_replay_bad_flags(recording: Path, tmp_path: Path, flags: list[str]) -> None:
    rrd = tmp_path / "v.rrd"
    rrd.write_bytes(b"old view")
    one_error_line(cli(["replay", recording, "--rrd", rrd, "--force", *flags]))
    assert rrd.read_bytes() == b"old view"


def test_replay_json(recording: Path, tmp_path: Path) -> None:
    result = cli(["replay", recording, "--rrd", tmp_path / "v.rrd", "--json"])
    assert result.rc == 0, result.err
    assert json.loads(result.out)["frames"] > 0
    assert (tmp_path / "v.rrd").stat().st_size > 0
    assert [p.name for p in tmp_path.iterdir()] == ["v.rrd"]


# -- rig recover -----------------------------------------------------------------------------
def test_recover_nothing_keeps_good_output(recording: Path, tmp_path: Path) -> None:
    trunc = tmp_path / "trunc.mcap"
    trunc.write_bytes(recording.read_bytes()[:600])
    good = tmp_path / "good.mcap"
    good.write_bytes(recording.read_bytes())
    before = digest(good)
    one_error_line(cli(["recover", trunc, "-o", good]), "--force")
    one_error_line(cli(["recover", trunc, "-o", good, "--force"]), "nothing could be recovered")
    same(good, before)


def test_recover_onto_input_or_folder(recording: Path, tmp_path: Path) -> None:
    before = digest(recording)
    one_error_line(cli(["recover", recording, "-o", recording, "--force"]), "the input")
    one_error_line(cli(["recover", recording, "-o", tmp_path]), "folder")
    same(recording, before)


# -- analyze, simulate, stability ------------------------------------------------------------
def test_analyze_out_refuses_existing_figure(recording: Path, tmp_path: Path) -> None:
    out = tmp_path / "figs"
    out.mkdir()
    (out / "tob_curves.png").write_bytes(b"old figure")
    one_error_line(cli(["analyze", recording, "--out", out, "--no-step-figures", "--json"]),
                   "--force")
    assert (out / "tob_curves.png").read_bytes() == b"old figure"
    result = cli(["analyze", recording, "--out", out, "--no-step-figures", "--json", "--force"])
    assert result.rc == 0, result.err
    figures = json.loads(result.out)["figures"]
    assert figures and all(Path(f).parent == out and Path(f).exists() for f in figures)
    assert (out / "tob_curves.png").read_bytes() != b"old figure"
    assert [p.name for p in tmp_path.iterdir()] == ["figs"]  # no temporary folder left


def test_simulate_out_refuses_existing(existing: Path, tmp_path: Path) -> None:
    out = tmp_path / "h.csv"
    out.write_text("keep\n")
    one_error_line(cli(["simulate", "--omega0", "5", "--v", "1", "--duration", "0.5",
                        "--out", out]), "--force")
    assert out.read_text() == "keep\n"


def test_stability_chart_outputs_checked_first(tmp_path: Path) -> None:
    one_error_line(cli(["stability", "chart", "--out", tmp_path / "x.mcap"]), "--out")
    csv = tmp_path / "c.csv"
    csv.write_text("keep\n")
    one_error_line(cli(["stability", "chart", "--omega0", "1:2:2", "--v", "0:1:2",
                        "--workers", "1", "--csv", csv]), "--force")
    assert csv.read_text() == "keep\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.csv"]


def test_run_tob_rrd_refused_before_the_run(tmp_path: Path) -> None:
    rrd = tmp_path / "view.rrd"
    rrd.write_bytes(b"old view")
    one_error_line(cli(["run", "tob", "--protocol", QUICK_PROTOCOL, "--out",
                        tmp_path / "rec", "--rrd", rrd, "--quiet"]), "--force")
    assert rrd.read_bytes() == b"old view"
    assert not (tmp_path / "rec").exists()  # refused before anything was opened


# -- rig info --------------------------------------------------------------------------------
def test_info_escapes_control_characters(tmp_path: Path) -> None:
    from rig.recording.writer import Recorder

    path = tmp_path / "evil.mcap"
    with Recorder(path, metadata={"session": {"operator": "eve\x1b[2J\x1b]0;pwned\x07",
                                               "notes": "a\u202eb\rc"}}):
        pass
    result = cli(["info", path])
    assert result.rc == 0, result.err
    assert "\x1b" not in result.out and "\x07" not in result.out and "\u202e" not in result.out
    assert "\r" not in result.out
    assert "\\x1b[2J" in result.out and "\\u202e" in result.out
