"""Which history column is which signal, for ``prosumer-daemon identify`` (pydantic boundary).

A mapping file (YAML) names the time column, optional per-column scale factors, and for each room
(and optionally the tank) the column of every model role. ``load_mapping`` reads it through the
shared loader ``prosumer_daemon.yamlconfig`` (unknown and duplicate keys refused, every problem as
``<yaml.path> (line N): <message> (got <value>)``); ``parse_mapping`` checks an already-loaded
mapping by the same rules (without line numbers).
"""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, Field

from prosumer_daemon.yamlconfig import (
    Problem,
    StrictModel,
    YamlDocument,
    document,
    read_yaml,
    validate,
)

SUBJECT = "identification mapping"


class RoomColumns(StrictModel):
    t_room_c: str
    phi_sh_kw: str = Field(description="thermal power kW, or a heating signal (b is then per unit)")
    t_amb_c: str
    ghi_w_per_m2: str | None = None


class TankColumns(StrictModel):
    t_dhw_c: str
    phi_dhw_kw: str
    draw_l: str | None = None
    t_amb_c: str | None = None


class IdentifyMapping(StrictModel):
    time_column: str = "t"
    separator: str = ","
    step_min: int = Field(15, gt=0)
    k_steps: int = Field(96, gt=0)
    huber_delta: float = Field(0.2, gt=0)
    scale: dict[str, float] = Field(default_factory=dict)
    rooms: dict[str, RoomColumns] = Field(default_factory=dict)
    tank: TankColumns | None = None


def _something_to_identify(m: IdentifyMapping) -> list[Problem]:
    if not m.rooms and m.tank is None:
        return [Problem((), "nothing to identify: give 'rooms' and/or 'tank'")]
    return []


def _validate(doc: YamlDocument) -> IdentifyMapping:
    return validate(doc, IdentifyMapping, SUBJECT, checks=_something_to_identify)


def parse_mapping(data: object, source: str = "<mapping>") -> IdentifyMapping:
    """Validate an already-loaded mapping; ``ConfigError`` lists every problem."""
    return _validate(document(data, source))


def load_mapping(path: str | Path) -> IdentifyMapping:
    """Read and validate the mapping YAML file; ``ConfigError`` lists every problem (with lines)."""
    return _validate(read_yaml(path))


def roles(columns: BaseModel) -> dict[str, str]:
    """role → column for the roles that are set."""
    return {k: v for k, v in columns.model_dump().items() if v is not None}
