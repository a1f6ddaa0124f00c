"""Per-step results of the TOB experiment: the record, the CSV/JSON tables and the plot.

The fields are the contract of docs/ARCHITECTURE.md (``/results/steps`` messages and the
results CSV/JSON columns); extra fields follow them.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from rig.values import json_safe


@dataclass
class StepResult:
    """The outcome of one speed step (SI units; rpm where the key says so)."""

    session: str
    stack_index: int
    n_disks: int
    wob_nominal_N: float
    wob_mean_N: float
    wob_std_N: float
    speed_cmd_rpm: float
    top_speed_mean_rpm: float
    bottom_speed_mean_rpm: float
    tob_mean_Nm: float
    tob_std_Nm: float
    revolutions: float
    rop_m_per_h: float
    settled: bool
    settle_time_s: float
    window_start_s: float
    window_end_s: float
    tripped: bool
    stick_slip: bool
    # extras beyond the contract
    step_id: str = ""
    step_index: int = -1
    repeat: int = 0
    direction: str = "up"
    bottom_speed_std_rpm: float = math.nan
    tob_samples: int = 0
    stick_fraction: float = 0.0
    trip_reason: str = ""
    recording: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {k: _json_number(v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> StepResult:
        names = {f.name for f in fields(cls)}
        kwargs: dict[str, Any] = {
            k: (math.nan if v is None else v) for k, v in data.items() if k in names
        }
        return cls(**kwargs)


RESULT_COLUMNS: tuple[str, ...] = tuple(f.name for f in fields(StepResult))


def _json_number(v: Any) -> Any:
    """NaN and infinities are not JSON: they become null (:func:`rig.values.json_safe`)."""
    return json_safe(v)


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def write_results_csv(path: str | Path, results: Sequence[StepResult]) -> Path:
    """One row per step, the contract's columns first."""
    out = Path(path)
    tmp = out.with_name(out.name + ".tmp")
    with tmp.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=RESULT_COLUMNS)
        writer.writeheader()
        for r in results:
            row = {k: ("" if v is None else v) for k, v in r.to_dict().items()}
            writer.writerow(row)
    os.replace(tmp, out)
    return out


def write_results_json(
    path: str | Path, results: Sequence[StepResult], header: Mapping[str, Any] | None = None
) -> Path:
    """``{<header...>, "steps": [...]}``."""
    out = Path(path)
    doc: dict[str, Any] = dict(header or {})
    doc["steps"] = [r.to_dict() for r in results]
    _atomic_write(out, json.dumps(doc, indent=1, allow_nan=False) + "\n")
    return out


def read_results_json(path: str | Path) -> tuple[dict[str, Any], list[StepResult]]:
    doc = json.loads(Path(path).read_text(encoding="utf-8"))
    steps = [StepResult.from_dict(s) for s in doc.pop("steps", [])]
    return doc, steps


@dataclass
class Curve:
    """The steps of one WOB stack, sorted by speed, as plotted."""

    wob_nominal_N: float
    speed_rpm: list[float] = field(default_factory=list)
    tob_Nm: list[float] = field(default_factory=list)
    tob_std_Nm: list[float] = field(default_factory=list)
    direction: list[str] = field(default_factory=list)


def tob_curves(results: Iterable[StepResult], speed: str = "bottom") -> list[Curve]:
    """TOB against mean speed per stack (usable steps only: not tripped, finite values)."""
    by_stack: dict[int, Curve] = {}
    for r in results:
        x = r.bottom_speed_mean_rpm if speed == "bottom" else r.top_speed_mean_rpm
        if r.tripped or not (math.isfinite(x) and math.isfinite(r.tob_mean_Nm)):
            continue
        c = by_stack.setdefault(r.stack_index, Curve(r.wob_nominal_N))
        c.speed_rpm.append(x)
        c.tob_Nm.append(r.tob_mean_Nm)
        c.tob_std_Nm.append(r.tob_std_Nm if math.isfinite(r.tob_std_Nm) else 0.0)
        c.direction.append(r.direction)
    curves = [by_stack[k] for k in sorted(by_stack)]
    for c in curves:
        order = sorted(range(len(c.speed_rpm)), key=lambda i: c.speed_rpm[i])
        c.speed_rpm = [c.speed_rpm[i] for i in order]
        c.tob_Nm = [c.tob_Nm[i] for i in order]
        c.tob_std_Nm = [c.tob_std_Nm[i] for i in order]
        c.direction = [c.direction[i] for i in order]
    return curves


def plot_tob_curves(
    path: str | Path, results: Sequence[StepResult], title: str = "TOB characteristic"
) -> Path:
    """PNG of TOB against bottom (bit) speed, one curve per WOB, error bars = 1 std (Fig. 5)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = tob_curves(results)
    fig, ax = plt.subplots(figsize=(9.5, 5.5), dpi=120)
    cmap = plt.get_cmap("viridis")
    n = max(len(curves), 1)
    for k, c in enumerate(curves):
        color = cmap(k / max(n - 1, 1))
        label = f"WOB {c.wob_nominal_N / 1000:.2f} kN"
        for direction, marker, ls in (("up", "o", "-"), ("down", "s", "--")):
            idx = [i for i, d in enumerate(c.direction) if d == direction]
            if not idx:
                continue
            ax.errorbar(
                [c.speed_rpm[i] for i in idx],
                [c.tob_Nm[i] for i in idx],
                yerr=[c.tob_std_Nm[i] for i in idx],
                color=color,
                marker=marker,
                markersize=4,
                linestyle=ls,
                linewidth=1.2,
                capsize=2.5,
                label=label if direction == "up" or "up" not in c.direction else None,
            )
    tripped = [r for r in results if r.tripped]
    if tripped:
        ax.plot([], [], " ", label=f"{len(tripped)} tripped step(s) not shown")
    ax.set_xlabel("bit (bottom) speed [rpm]")
    ax.set_ylabel("TOB [N m]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    if curves or tripped:
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out)
    plt.close(fig)
    return out
