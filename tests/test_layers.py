"""The layer table of ``tools/check_imports.py``: fake trees in ``tmp_path`` and the real one."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _checker():
    spec = importlib.util.spec_from_file_location("check_imports_layers",
                                                  ROOT / "tools" / "check_imports.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


check = _checker()

# A clean little tree: every import goes to its own layer or a lower one.
CLEAN = {
    "prosumer_daemon/__init__.py": '__version__ = "0"\n',
    "prosumer_daemon/errors.py": "class Error(Exception): ...\n",
    "prosumer_daemon/yamlconfig.py": "from prosumer_daemon.errors import Error\n",
    "prosumer_daemon/ports.py": "from prosumer_daemon.domain.signals import Signals\n",
    "prosumer_daemon/config.py": "from prosumer_daemon.domain import params\n",
    "prosumer_daemon/domain/__init__.py": "",
    "prosumer_daemon/domain/params.py": "from prosumer_daemon import __version__\n",
    "prosumer_daemon/domain/signals.py": "from .params import x\nfrom ..errors import Error\n",
    "prosumer_daemon/models/__init__.py": "",
    "prosumer_daemon/models/assets.py": "from prosumer_daemon.domain import params\n",
    "prosumer_daemon/optimization/__init__.py": "",
    "prosumer_daemon/optimization/mpc.py": (
        "import numpy\nfrom prosumer_daemon.models.assets import Battery\n"
        "from prosumer_daemon.config import load\nfrom . import problem\n"),
    "prosumer_daemon/optimization/problem.py": "",
    "prosumer_daemon/forecasting/__init__.py": "",
    "prosumer_daemon/forecasting/builder.py": "from prosumer_daemon.ports import Port\n",
    "prosumer_daemon/flex/__init__.py": "",
    "prosumer_daemon/flex/messages.py": "from prosumer_daemon.errors import Error\n",
    "prosumer_daemon/flex/service.py": "from prosumer_daemon.optimization import mpc\n",
    "prosumer_daemon/runtime/__init__.py": "",
    "prosumer_daemon/runtime/cycle.py": (
        "from prosumer_daemon.flex import service\n"
        "def later():\n    from prosumer_daemon.forecasting.builder import build\n"),
    "prosumer_daemon/simulation/__init__.py": "",
    "prosumer_daemon/simulation/twin/__init__.py": "from prosumer_daemon.runtime import cycle\n",
    "prosumer_daemon/app.py": (
        "from prosumer_daemon.simulation.twin import Twin\n"
        "def build():\n    import adapters.modbus.device\n    from adapters import points\n"),
    "prosumer_daemon/cli.py": "from prosumer_daemon import app\n",
    "prosumer_daemon/preflight.py": "from adapters.points import PointMap\n",
    "adapters/__init__.py": "",
    "adapters/points.py": (
        "import yaml\nfrom prosumer_daemon import errors, ports\n"
        "from prosumer_daemon.yamlconfig import load\n"
        "from prosumer_daemon.domain.signals import Signals\n"),
    "adapters/modbus/__init__.py": "",
    "adapters/modbus/device.py": (
        "from prosumer_daemon.ports import Device\nfrom ..points import PointMap\n"
        "from prosumer_daemon.flex.messages import FlexRequest\n"),
    "adapters/sim/__init__.py": "",
    "adapters/sim/servers.py": "from adapters.modbus import device\n",
}


def tree(tmp_path, **changes):
    """Write CLEAN with ``changes`` (path with ``/`` as ``__``, ``.py`` dropped) applied."""
    files = dict(CLEAN)
    files.update({key.replace("__", "/") + ".py": text for key, text in changes.items()})
    for rel, text in files.items():
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    return tmp_path


def test_clean_tree_passes(tmp_path, capsys):
    root = tree(tmp_path)
    assert check.offences(root) == []
    assert check.main(["check_imports.py", str(root)]) == 0
    assert "OK" in capsys.readouterr().out


def test_upward_import_fails_with_file_and_line(tmp_path, capsys):
    root = tree(tmp_path, prosumer_daemon__domain__x="import os\n\n"
                "from prosumer_daemon.runtime import cycle\n")
    expected = ("prosumer_daemon/domain/x.py:3: prosumer_daemon.domain.x imports "
                "prosumer_daemon.runtime.cycle (domain may not import runtime)")
    assert check.offences(root) == [expected]
    assert check.main(["check_imports.py", str(root)]) == 1
    assert capsys.readouterr().out.splitlines() == [expected]


def test_lazy_upward_import_inside_a_function_fails(tmp_path):
    root = tree(tmp_path, prosumer_daemon__models__lazy=(
        "def f():\n    if True:\n        import prosumer_daemon.simulation.twin\n"))
    assert check.offences(root) == [
        "prosumer_daemon/models/lazy.py:3: prosumer_daemon.models.lazy imports "
        "prosumer_daemon.simulation.twin (models may not import simulation)"]


def test_dynamic_import_with_a_literal_name_fails(tmp_path):
    root = tree(tmp_path, prosumer_daemon__domain__dyn=(
        "import importlib\ndef f():\n    return importlib.import_module('adapters.points')\n"))
    assert check.offences(root) == [
        "prosumer_daemon/domain/dyn.py:3: prosumer_daemon.domain.dyn imports adapters.points "
        "(domain may not import adapters)"]


@pytest.mark.parametrize(("src", "text", "why"), [
    ("optimization/side", "from prosumer_daemon.forecasting.builder import b\n",
     "optimization may not import forecasting"),
    ("control/side", "import prosumer_daemon.flex.service\n", "control may not import flex"),
    ("flex/side", "from prosumer_daemon.control import baseline\n",
     "flex may not import control"),
])
def test_sideways_import_fails(tmp_path, src, text, why):
    if src.startswith("control/"):
        (tmp_path / "prosumer_daemon/control").mkdir(parents=True)
        (tmp_path / "prosumer_daemon/control/__init__.py").write_text("")
        (tmp_path / "prosumer_daemon/control/baseline.py").write_text("")
    root = tree(tmp_path, **{"prosumer_daemon__" + src.replace("/", "__"): text})
    found = check.offences(root)
    assert len(found) == 1 and found[0].startswith(f"prosumer_daemon/{src}.py:1: ")
    assert found[0].endswith(f"({why})")


def test_relative_upward_import_fails(tmp_path):
    root = tree(tmp_path, prosumer_daemon__domain__rel="from ..runtime import cycle\n",
                prosumer_daemon__domain__rel2="from .. import runtime\n")
    assert check.offences(root) == [
        "prosumer_daemon/domain/rel.py:1: prosumer_daemon.domain.rel imports "
        "prosumer_daemon.runtime.cycle (domain may not import runtime)",
        "prosumer_daemon/domain/rel2.py:1: prosumer_daemon.domain.rel2 imports "
        "prosumer_daemon.runtime (domain may not import runtime)"]


def test_subpackages_inherit_their_layer(tmp_path):
    root = tree(tmp_path, prosumer_daemon__simulation__twin__deep="from ...app import build\n",
                prosumer_daemon__flex__schema__x="from prosumer_daemon.runtime import cycle\n")
    assert check.offences(root) == [
        "prosumer_daemon/flex/schema/x.py:1: prosumer_daemon.flex.schema.x imports "
        "prosumer_daemon.runtime.cycle (flex may not import runtime)",
        "prosumer_daemon/simulation/twin/deep.py:1: prosumer_daemon.simulation.twin.deep imports "
        "prosumer_daemon.app (simulation may not import app)"]


def test_ports_may_import_only_domain_and_base(tmp_path):
    root = tree(tmp_path, prosumer_daemon__ports=(
        "from prosumer_daemon.domain.signals import S\nfrom prosumer_daemon.errors import E\n"
        "from prosumer_daemon.models.assets import Battery\n"))
    assert check.offences(root) == [
        "prosumer_daemon/ports.py:3: prosumer_daemon.ports imports prosumer_daemon.models.assets "
        "(ports may not import models)"]


def test_adapters_may_import_ports_but_not_optimization(tmp_path):
    root = tree(tmp_path, adapters__opt=(
        "from prosumer_daemon.ports import Device\n"
        "from prosumer_daemon.optimization import mpc\n"
        "from prosumer_daemon.flex import messages, service\n"),
                adapters__sim__plc="def f():\n    import prosumer_daemon.runtime.cycle\n")
    assert check.offences(root) == [
        "adapters/opt.py:2: adapters.opt imports prosumer_daemon.optimization.mpc "
        "(adapters may not import optimization)",
        "adapters/opt.py:3: adapters.opt imports prosumer_daemon.flex.service "
        "(adapters may not import flex)",
        "adapters/sim/plc.py:2: adapters.sim.plc imports prosumer_daemon.runtime.cycle "
        "(adapters may not import runtime)"]


def test_only_the_app_layer_may_import_adapters(tmp_path):
    root = tree(tmp_path, prosumer_daemon__runtime__x="from adapters.modbus import device\n",
                prosumer_daemon__cli="def main():\n    import adapters.points\n")
    assert check.offences(root) == [
        "prosumer_daemon/runtime/x.py:1: prosumer_daemon.runtime.x imports "
        "adapters.modbus.device (runtime may not import adapters)"]


def test_a_module_in_no_layer_is_reported(tmp_path):
    root = tree(tmp_path, prosumer_daemon__stray="import os\n",
                prosumer_daemon__domain__y="from prosumer_daemon.stray import z\n")
    assert check.offences(root) == [
        "prosumer_daemon/domain/y.py:1: prosumer_daemon.domain.y imports prosumer_daemon.stray "
        "(prosumer_daemon.stray is in no layer)",
        "prosumer_daemon/stray.py:1: prosumer_daemon.stray is in no layer (add it to LAYERS)"]


def test_real_repository_passes():
    assert check.offences(ROOT) == []
