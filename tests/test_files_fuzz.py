"""Fuzz: mutated copies of a small recording through info, export, recover, replay --rrd and
analyze (in-process). No traceback, exit 0 or 2 only, and ``rig recover`` keeps every chunk the
mutation left untouched (when the channels it needs are known: its own chunk-1 definitions or
an intact summary).

Mutations (seeded, reproducible): bit flips, truncations, duplicated chunks, swapped chunks,
zeroed ranges, and flips aimed at chunk headers and at the summary section. FUZZ_CASES sets
the count (default 400: about 85 s on an idle 2-core machine, 3 min on a loaded one),
FUZZ_SEED the seed. (1400 cases with FUZZ_SEED=7 passed too.)
"""

from __future__ import annotations

import os
import random
from pathlib import Path

import pytest

from tests.files_support import ChunkInfo, chunks_of, cli, make_recording, messages_of

CASES = int(os.environ.get("FUZZ_CASES", "400"))
SEED = int(os.environ.get("FUZZ_SEED", "20261216"))
KINDS = ("flip", "truncate", "duplicate", "swap", "zero", "flip_header", "flip_summary")


@pytest.fixture(scope="module")
def original(tmp_path_factory: pytest.TempPathFactory) -> tuple[bytes, list[ChunkInfo], int]:
    path = make_recording(tmp_path_factory.mktemp("fuzz") / "small.mcap")
    chunks = chunks_of(path)
    assert len(chunks) >= 6
    data = path.read_bytes()
    summary_start = int.from_bytes(data[-8 - 29 + 9 : -8 - 29 + 17], "little")
    return data, chunks, summary_start


def mutate(data: bytes, chunks: list[ChunkInfo], summary_start: int,
           rng: random.Random, kind: str) -> bytes:
    buf = bytearray(data)
    if kind == "flip":
        for _ in range(rng.randint(1, 8)):
            i = rng.randrange(8, len(buf))
            buf[i] ^= 1 << rng.randrange(8)
    elif kind == "flip_header":
        c = rng.choice(chunks)
        i = c.offset + rng.randrange(0, 60)
        buf[i] ^= 1 << rng.randrange(8)
    elif kind == "flip_summary":
        i = rng.randrange(summary_start, len(buf))
        buf[i] ^= 1 << rng.randrange(8)
    elif kind == "truncate":
        return bytes(buf[: rng.randrange(9, len(buf))])
    elif kind == "zero":
        start = rng.randrange(8, len(buf))
        n = rng.choice((1, 8, 64, 512, 4096, 20000))
        buf[start : start + n] = bytes(len(buf[start : start + n]))
    elif kind == "duplicate":
        c = rng.choice(chunks)
        piece = data[c.offset : c.offset + c.length]
        at = rng.choice(chunks).offset
        return data[:at] + piece + data[at:]
    elif kind == "swap":
        a, b = sorted(rng.sample(range(len(chunks)), 2))
        ca, cb = chunks[a], chunks[b]
        pa = data[ca.offset : ca.offset + ca.length]
        pb = data[cb.offset : cb.offset + cb.length]
        return (data[: ca.offset] + pb + data[ca.offset + ca.length : cb.offset] + pa
                + data[cb.offset + cb.length :])
    return bytes(buf)


def expected_kept(mutated: bytes, data: bytes, chunks: list[ChunkInfo],
                  summary_start: int) -> set[tuple[str, int, int]]:
    """Messages of every chunk found intact in the mutated file, if their channels are known."""
    # the summary helps only where the offsets it holds still hold (no bytes added or cut)
    summary_intact = len(mutated) == len(data) and mutated.endswith(data[summary_start:])
    intact = [c for c in chunks if mutated.find(data[c.offset : c.offset + c.length]) >= 0]
    definitions = [c for c in chunks if c.has_channels]
    channels_known = summary_intact or all(c in intact for c in definitions)
    if not channels_known:
        return set()
    return set().union(*(c.messages for c in intact)) if intact else set()


@pytest.mark.timeout(1200)  # the suite's 600 s is too tight on a shared, loaded machine
def test_fuzz_mutated_recordings(original: tuple[bytes, list[ChunkInfo], int],
                                 tmp_path: Path) -> None:
    data, chunks, summary_start = original
    rng = random.Random(SEED)
    seen_rc: dict[str, set[int]] = {}
    for case in range(CASES):
        kind = KINDS[case % len(KINDS)]
        mutated = mutate(data, chunks, summary_start, rng, kind)
        src = tmp_path / f"case{case:03d}.mcap"
        src.write_bytes(mutated)
        fixed = tmp_path / "fixed.mcap"
        runs = {
            "info": ["info", src],
            "export": ["export", src, "--format", "candump", "-o", tmp_path / "out.log",
                       "--force"],
            "recover": ["recover", src, "-o", fixed, "--force"],
            "replay": ["replay", src, "--rrd", tmp_path / "out.rrd", "--force"],
            "analyze": ["analyze", src, "--no-figures", "--json"],
        }
        for name, argv in runs.items():
            try:
                result = cli(argv)
            except Exception as err:  # a traceback: the one thing the contract forbids
                raise AssertionError(f"case {case} ({kind}): rig {name} raised {err!r}") from err
            assert result.rc in (0, 2), (case, kind, name, result.rc, result.err)
            assert "Traceback" not in result.err, (case, kind, name, result.err)
            if result.rc == 2:
                errors = [ln for ln in result.err.splitlines() if ln.startswith("rig ")]
                assert len(errors) == 1, (case, kind, name, result.err)
            seen_rc.setdefault(name, set()).add(result.rc)
            if name == "recover":
                want = expected_kept(mutated, data, chunks, summary_start)
                got = messages_of(fixed) if result.rc == 0 else set()
                missing = want - got
                assert not missing, (case, kind, f"{len(missing)} messages of intact chunks "
                                     f"lost", result.out)
                fixed.unlink(missing_ok=True)
        src.unlink()
    # the fuzz did reach both outcomes of every command
    for name in ("info", "export", "recover"):
        assert seen_rc[name] == {0, 2}, (name, seen_rc[name])
