"""The systemd unit's sandboxing (issue 6, item 4): ``systemd-analyze security --offline=yes``
rates ``deploy/prosumer-daemon.service`` at an overall exposure ≤ 2.0 (README: 1.2 "OK"), and
the settings the threat model relies on are present. Skipped where systemd-analyze is missing.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parents[2] / "deploy/prosumer-daemon.service"
MAX_EXPOSURE = 2.0


def _settings() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in UNIT.read_text(encoding="utf-8").splitlines():
        if "=" in line and not line.lstrip().startswith(("#", ";", "[")):
            key, value = line.split("=", 1)
            out.setdefault(key.strip(), []).append(value.strip())
    return out


def test_unit_runs_unprivileged_with_secrets_as_credentials():
    s = _settings()
    assert s["User"] == ["prosumer-daemon"] and s["NoNewPrivileges"] == ["yes"]
    assert s["CapabilityBoundingSet"] == [""] and s["ProtectSystem"] == ["strict"]
    assert s["PrivateUsers"] == ["yes"] and s["IPAddressDeny"] == ["any"]
    assert all(v.split(":", 1)[1].startswith("/etc/prosumer-daemon/credentials/")
               for v in s["LoadCredential"])
    assert not any(re.search(r"(?i)password|token|secret", v)
                   for key in ("Environment", "ExecStart") for v in s.get(key, []))


@pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                    reason="systemd-analyze is not installed (Debian: apt-get install systemd)")
def test_systemd_analyze_exposure_is_at_most_2(tmp_path):
    proc = subprocess.run(
        ["systemd-analyze", "security", "--offline=yes", "--no-pager", str(UNIT)],
        capture_output=True, text=True, timeout=60, cwd=tmp_path)
    text = proc.stdout + proc.stderr
    m = re.search(r"Overall exposure level for \S+: (\d+(?:\.\d+)?)", text)
    if m is None and "--offline" in text and "unrecognized" in text:
        pytest.skip("this systemd-analyze has no --offline (systemd < 250)")
    assert m is not None, text[-2000:]
    exposure = float(m.group(1))
    assert exposure <= MAX_EXPOSURE, f"exposure {exposure} > {MAX_EXPOSURE}:\n{text[-3000:]}"
