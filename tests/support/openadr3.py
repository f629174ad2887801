"""The OpenADR 3 VEN tests' set-up: a VTN test double served on 127.0.0.1 (a free port below the
ephemeral range), its BL client (the DSO), a program with its envelope event, and VEN channels
without a worker thread (the test drives ``run_once``) dated at ``FLEX_T0``."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from adapters.dso.openadr3.channel import VenChannel, VenSettings
from adapters.dso.openadr3.mapping import DEFAULT_PAYLOAD_TYPES
from adapters.dso.openadr3.vtn_double import (
    BlClient,
    ClientCredentials,
    RunningVtn,
    VtnDouble,
    envelope_event,
)
from adapters.sim.proxy import free_port
from tests.support.factories import FLEX_SITE, FLEX_T0

VEN_ID, VEN_SECRET = "ven-building-1", "Ven-S3cret-0123456789"
OTHER_ID, OTHER_SECRET = "ven-other", "Other-S3cret-0123456789"
BL_ID, BL_SECRET = "dso-bl", "Bl-S3cret-0123456789"
PROGRAM = "flex-north"
TARGET = "X_FLEX_POWER_TARGET"


@dataclass
class Vtn:
    double: VtnDouble
    server: RunningVtn
    bl: BlClient
    program: dict
    envelope_event: dict

    @property
    def url(self) -> str:
        return self.server.url

    def settings(self, **kw) -> VenSettings:
        base = VenSettings(self.url, VEN_ID, VEN_SECRET, program=PROGRAM, ven_name="building-1",
                           resource_name="building-1-grid", poll_s=3600.0, timeout_s=2.0,
                           retries=1, flush_s=5.0,
                           request_payload_types={**DEFAULT_PAYLOAD_TYPES, TARGET: "POWER"})
        return replace(base, **kw)

    def channel(self, state_dir: Path, *, clock=lambda: FLEX_T0, start: bool = False, **kw
                ) -> VenChannel:
        return VenChannel(self.settings(**kw), site_id=FLEX_SITE, state_dir=state_dir,
                          clock=clock, start=start)

    def ven_violations(self) -> list[str]:
        return [v for v in self.double.violations if v.startswith(f"client {VEN_ID}:")
                or v.startswith("client -:") or v.startswith("double:")]


def start_vtn(token_ttl_s: float = 3600.0) -> Vtn:
    double = VtnDouble([ClientCredentials(VEN_ID, VEN_SECRET, "VEN"),
                        ClientCredentials(OTHER_ID, OTHER_SECRET, "VEN"),
                        ClientCredentials(BL_ID, BL_SECRET, "BL")], token_ttl_s=token_ttl_s)
    server = RunningVtn(double, free_port()).start()
    bl = BlClient(server.url, BL_ID, BL_SECRET)
    program = bl.create_program(PROGRAM)
    env = bl.create_event(envelope_event(program["id"]))
    return Vtn(double, server, bl, program, env)
