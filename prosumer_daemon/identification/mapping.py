"""Which history column is which signal, for ``prosumer-daemon identify`` (pydantic boundary).

A mapping file (YAML) names the time column, optional per-column scale factors, and for each room
(and optionally the tank) the column of every model role. Parsing only; reading files is the
composition root's job.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from prosumer_daemon.errors import ConfigError


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class RoomColumns(_Strict):
    t_room_c: str
    phi_sh_kw: str = Field(description="thermal power kW, or a heating signal (b is then per unit)")
    t_amb_c: str
    ghi_w_per_m2: str | None = None


class TankColumns(_Strict):
    t_dhw_c: str
    phi_dhw_kw: str
    draw_l: str | None = None
    t_amb_c: str | None = None


class IdentifyMapping(_Strict):
    time_column: str = "t"
    separator: str = ","
    step_min: int = Field(15, gt=0)
    k_steps: int = Field(96, gt=0)
    huber_delta: float = Field(0.2, gt=0)
    scale: dict[str, float] = Field(default_factory=dict)
    rooms: dict[str, RoomColumns] = Field(default_factory=dict)
    tank: TankColumns | None = None


def parse_mapping(data: object, source: str = "<mapping>") -> IdentifyMapping:
    try:
        m = IdentifyMapping.model_validate(data)
    except ValidationError as err:
        problems = [(".".join(str(p) for p in e["loc"]), f"{e['msg']} (got {e.get('input')!r})")
                    for e in err.errors()]
        raise ConfigError(f"{source}: " + "; ".join(f"{p}: {m}" for p, m in problems),
                          problems) from err
    if not m.rooms and m.tank is None:
        raise ConfigError(f"{source}: nothing to identify: give 'rooms' and/or 'tank'")
    return m


def roles(columns: BaseModel) -> dict[str, str]:
    """role → column for the roles that are set."""
    return {k: v for k, v in columns.model_dump().items() if v is not None}
