"""A field device in process memory (the ``FieldDevice`` port), for the virtual testbed.

The PLC's memory for the points of one point map: a write checks every point as the real
adapters do (``points.refusal``: unknown, read-only, type, range) and stores what the wire would
carry (integers scaled and rounded, REAL as float32), each point on its own (no rollback), then
reads back (connecting on demand, as the real adapters do); ``values`` is what the PLC program
sees. No network: ``simulate`` runs thousands of
cycles through it; ``demo`` uses the simulated OPC UA / Modbus servers instead.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from adapters.points import Point, PointMap, from_raw, refusal, to_raw
from prosumer_daemon.domain.params import SiteParams
from prosumer_daemon.ports import PointStatus, WriteResult


class MemoryDevice:
    def __init__(self, point_map: PointMap):
        self.map = point_map
        self.name = point_map.device.name
        self.values: dict[str, float | bool | int] = {}
        self._connected = False

    @property
    def connected(self) -> bool:
        return self._connected

    async def connect(self) -> None:
        self._connected = True

    async def close(self) -> None:
        self._connected = False

    def _stored(self, name: str, value):
        p = self.map.points[name]
        if p.type == "BOOL":
            return bool(value)
        raw = to_raw(p, value)
        if p.type == "REAL":
            raw = float(np.float32(raw))
        v = from_raw(p, raw)
        return int(v) if p.is_integer and p.scale == 1 and p.offset == 0 else v

    def _initial(self, name: str):
        return self._stored(name, 0)

    async def read(self, points: Sequence[str]) -> dict[str, PointStatus]:
        self._connected = True  # as the real adapters: connect on demand
        out = {}
        for n in points:
            if n not in self.map.points:
                out[n] = PointStatus(n, False, error=f"{n}: unknown point")
            else:
                out[n] = PointStatus(n, True, self.values.get(n, self._initial(n)))
        return out

    async def write(self, values: Mapping[str, float | bool | int]) -> WriteResult:
        self._connected = True
        statuses = []
        for n, v in values.items():
            why = refusal(n, self.map.points.get(n), v)
            if why:
                statuses.append(PointStatus(n, False, None, why))
                continue
            self.values[n] = self._stored(n, v)
            statuses.append(PointStatus(n, True, self.values[n]))
        # as the real adapters: verified when every point written read back equal (a refused
        # point was not written); nothing written, nothing verified
        return WriteResult(tuple(statuses), verified=any(s.ok for s in statuses))

def testbed_maps(site: SiteParams, plc_example: PointMap, inverter_example: PointMap
                 ) -> tuple[PointMap, PointMap]:
    """The PLC and inverter point maps of a virtual building: the example maps with one
    ``phi_sh_<room>_kw`` per room of ``site`` (the example's first room point as the pattern,
    its maximum the room's), and without the grid-target points when the site has no such mode
    (``flex.grid_target_mode`` false); with a ``battery_self_consumption`` switch (the inverter's
self-consumption work mode, for the ``selfconsumption`` baseline) added if the example has none."""
    pts = dict(plc_example.points)
    rooms = [n for n in pts if n.startswith("phi_sh_")]
    pattern = pts[rooms[0]]
    for n in rooms:
        del pts[n]
    sh = site.space_heating
    for r in site.rooms:
        hi = r.phi_max_kw if r.phi_max_kw is not None else sh.p_max_kw * sh.cop
        pts[f"phi_sh_{r.name}_kw"] = pattern.model_copy(update={
            "node": f"s=MAIN.stSupervisor.fPhiSh_{r.name}", "max": float(hi), "description": ""})
    plc = plc_example.model_copy(update={"points": pts})
    inv_pts = dict(inverter_example.points)
    if "battery_self_consumption" not in inv_pts:  # the inverter's work-mode register
        free = 1 + max(p.address + p.n_registers - 1 for p in inv_pts.values())
        inv_pts["battery_self_consumption"] = Point(type="BOOL", address=free, writable=True)
    if not site.flex.grid_target_mode:
        for n in ("p_flex_target_kw", "flex_target_enable", "p_import_cap_kw",
                  "p_export_cap_kw", "grid_limit_enable"):
            inv_pts.pop(n, None)
    return plc, inverter_example.model_copy(update={"points": inv_pts})
