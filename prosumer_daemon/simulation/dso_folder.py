"""The DSO side of the file channel, for ``prosumer-daemon dso-emulator``: reads the building's
``outbox/`` (envelopes, answers, delivery reports) and drops requests into ``inbox/`` (written to
a dotfile and renamed, as ``adapters.dso.files.FileChannel`` asks). Decisions come from the pure
``prosumer_daemon.simulation.dso_emulator``."""

from __future__ import annotations

import json
import os
import uuid
from datetime import datetime
from pathlib import Path

import numpy as np

from prosumer_daemon.flex.bands import Bands
from prosumer_daemon.simulation.dso_emulator import Ledger, Planned, sample_request


class FileDso:
    """One emulated DSO working on the folder ``root`` of a FileChannel."""

    def __init__(self, root: Path | str, seed: int = 0, inside_share: float = 0.75,
                 script: list[dict] | None = None):
        self.root = Path(root)
        self.inbox, self.outbox = self.root / "inbox", self.root / "outbox"
        self.inbox.mkdir(parents=True, exist_ok=True)
        self.outbox.mkdir(parents=True, exist_ok=True)
        self.rng = np.random.default_rng(seed)
        self.inside_share = inside_share
        self.ledger = Ledger()
        self._seen: set[str] = set()
        self._last_envelope: str | None = None
        self._script = list(script or [])

    def latest_envelope(self) -> dict | None:
        p = self.outbox / "envelope-latest.json"
        if not p.exists():
            return None
        return json.loads(p.read_text())

    def busy(self) -> list[tuple[datetime, datetime]]:
        """Windows of its own requests that are accepted or not answered yet."""
        out = []
        for rid, p in self.ledger.planned.items():
            a = self.ledger.answers.get(rid)
            if a is None or a.get("result") == "ACCEPTED":
                m = p.message
                out.append((datetime.fromisoformat(m["window_start"]),
                            datetime.fromisoformat(m["window_end"])))
        return out

    def send(self, planned: Planned) -> Path:
        name = f"request-{planned.request_id}.json"
        tmp = self.inbox / f".{name}"
        tmp.write_text(json.dumps(planned.message))
        os.replace(tmp, self.inbox / name)
        self.ledger.sent(planned)
        return self.inbox / name

    def step(self, now: datetime) -> Planned | None:
        """Read what the building answered; on a new envelope, send one random request."""
        for p in sorted(self.outbox.glob("*.json")):
            if p.name in self._seen or p.name.startswith("envelope-"):
                continue
            self._seen.add(p.name)
            try:
                self.ledger.receive(json.loads(p.read_text()))
            except (OSError, ValueError):
                continue
        env = self.latest_envelope()
        if env is None or env["envelope_id"] == self._last_envelope:
            return None
        self._last_envelope = env["envelope_id"]
        if self._script:  # scripted requests go out with the first envelope seen
            sent = None
            for item in self._script:
                msg = {"type": "FlexRequest", "schema_version": "1.0",
                       "sent_at": now.isoformat(), "site_id": env["site_id"],
                       "request_id": item.get("request_id") or str(uuid.uuid4()),
                       "revision": int(item.get("revision", 1)),
                       "envelope_id": env["envelope_id"],
                       "window_start": item["window_start"], "window_end": item["window_end"],
                       "power_kw": float(item["power_kw"])}
                if item.get("tolerance_kw") is not None:
                    msg["tolerance_kw"] = float(item["tolerance_kw"])
                sent = Planned(msg, item.get("expect", "ACCEPTED"))
                self.send(sent)
            self._script = []
            return sent
        bands = Bands.from_lists([[tuple(b) for b in row] for row in env["bands"]],
                                 np.array([s["dt_h"] for s in env["steps"]], float))
        planned = sample_request(env, bands, self.rng, now,
                                 inside=bool(self.rng.random() < self.inside_share),
                                 busy=self.busy())
        if planned is not None:
            self.send(planned)
        return planned
