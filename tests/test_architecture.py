"""The import boundary: only the composition root may import adapters."""

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _checker():
    spec = importlib.util.spec_from_file_location("check_imports", ROOT / "tools/check_imports.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["check_imports"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_core_imports_adapters_only_in_app():
    assert _checker().offences(ROOT) == []


def test_checker_catches_an_offence(tmp_path):
    pkg = tmp_path / "prosumer_daemon" / "runtime"
    pkg.mkdir(parents=True)
    (tmp_path / "prosumer_daemon" / "app.py").write_text("import adapters.opcua\n")
    (pkg / "cycle.py").write_text("from adapters.modbus import client\n")
    assert _checker().offences(tmp_path) == [
        "prosumer_daemon/runtime/cycle.py:1: imports adapters.modbus "
        "(only app.py and preflight.py may)"]
