"""Drill-string model parameter files (``config/models/*.yaml``): model and loading.

Each parameter is ``{value: ..., note: "its source"}`` (or a bare value). The file is validated
here; :meth:`sim.model.params.PhysicalParams.from_mapping` only does the arithmetic.
"""

from __future__ import annotations

from fractions import Fraction as _Ratio
from pathlib import Path
from typing import Annotated, Any, Generic, TypeVar

from pydantic import BeforeValidator, Field, model_validator

from rig.config.loader import (
    ConfigModel,
    Integer,
    NonNegative,
    Number,
    Positive,
    fail,
    load,
    sim_rule,
)
from rig.config.paths import DEFAULT_MODEL
from sim.model.params import PhysicalParams, validate_blade_angles_deg

V = TypeVar("V")


def _ratio(value: Any) -> Any:
    """A fraction in [0, 1] given as a number or as ``"p/q"``."""
    expected = "a fraction in [0, 1] (number or 'p/q')"
    try:
        if isinstance(value, bool) or not isinstance(value, (str, int, float)):
            raise ValueError
        ratio = float(_Ratio(value)) if isinstance(value, str) else float(value)
    except (ValueError, ZeroDivisionError):
        raise fail(expected, value) from None
    if not 0.0 <= ratio <= 1.0:
        raise fail(expected, value)
    return ratio


class Entry(ConfigModel, Generic[V]):
    """One parameter: its value and where it comes from."""

    value: V
    note: str = ""

    @model_validator(mode="before")
    @classmethod
    def _bare(cls, data: Any) -> Any:
        return data if isinstance(data, dict) else {"value": data}


Angles = Annotated[list[Number], sim_rule(lambda v: validate_blade_angles_deg(v, "", "x"))]


class Parameters(ConfigModel):
    axial_stiffness_N_per_m: Entry[Positive]
    torsional_stiffness_Nm_per_rad: Entry[Positive]
    bha_mass_kg: Entry[Positive]
    drill_pipe_mass_kg: Entry[NonNegative]
    bha_inertia_kg_m2: Entry[Positive]
    drill_pipe_inertia_kg_m2: Entry[NonNegative]
    drill_pipe_lumped_fraction: Entry[Annotated[float, BeforeValidator(_ratio)]]
    bit_radius_m: Entry[Positive]
    wear_flat_length_m: Entry[NonNegative]
    rock_intrinsic_specific_energy_Pa: Entry[Positive]
    contact_pressure_Pa: Entry[NonNegative]
    friction_coefficient: Entry[NonNegative]
    cutter_inclination: Entry[Positive]
    cutter_orientation_gamma: Entry[NonNegative]
    axial_damping_ratio: Entry[NonNegative]
    torsional_damping_ratio: Entry[NonNegative]
    blades: Entry[Annotated[Integer, Field(ge=1)]] | None = None
    blade_angles_deg: Entry[Angles] | None = None

    @model_validator(mode="after")
    def _one_blade_form(self) -> Parameters:
        if (self.blades is None) == (self.blade_angles_deg is None):
            raise fail("exactly one of blades (count) or blade_angles_deg",
                       "both" if self.blades else "neither", "blades")
        return self


class ModelFile(ConfigModel):
    """The shape of a model parameter file."""

    model: str = ""
    source: str = ""
    parameters: Parameters


def load_model(path: str | Path | None = None) -> PhysicalParams:
    """Read and validate a model parameter file (default ``config/models/nandakumar2013.yaml``)."""
    file = Path(path) if path is not None else DEFAULT_MODEL
    params = load(ModelFile, file).parameters
    entries: dict[str, Entry[Any]] = {k: getattr(params, k) for k in Parameters.model_fields
                                      if getattr(params, k) is not None}
    return PhysicalParams.from_mapping({k: e.value for k, e in entries.items()},
                                       source_file=str(file),
                                       notes={k: e.note for k, e in entries.items()})

