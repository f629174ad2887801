"""One way to load configuration: every kind of YAML file goes through ``yamlconfig``.

For each kind (site, twin, scenario, daemon, historian mapping, point maps, identification mapping)
the shipped example is copied to ``tmp_path`` and changed: a key written twice is refused with an
error naming the file and both lines, an unknown key is refused naming the key and its line, all
in the one format ``<file>: N problem(s) in the <subject>:`` then
``  <yaml.path> (line N): <message> (got <value>)``. The schema models all derive from the one
``StrictModel``.
"""

from __future__ import annotations

import ast
import inspect
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
from pydantic import BaseModel

from adapters import points as points_module
from adapters.historian_sql import mapping as historian_module
from adapters.historian_sql.mapping import load_mapping as load_historian_mapping
from adapters.points import load_point_map
from prosumer_daemon import config as site_module
from prosumer_daemon import yamlconfig
from prosumer_daemon.config import load_site_config
from prosumer_daemon.errors import ConfigError
from prosumer_daemon.identification import mapping as identify_module
from prosumer_daemon.identification.mapping import load_mapping as load_identify_mapping
from prosumer_daemon.runtime import daemon_config as daemon_module
from prosumer_daemon.runtime.daemon_config import load_daemon_config
from prosumer_daemon.simulation import scenario_config as scenario_module
from prosumer_daemon.simulation.scenario_config import load_scenario
from prosumer_daemon.simulation.twin import load_twin_config
from prosumer_daemon.simulation.twin import schema as twin_schema
from prosumer_daemon.yamlconfig import StrictModel

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent


@dataclass(frozen=True)
class Kind:
    """One kind of YAML file: its loader, shipped example, and the line the tests change."""

    name: str
    load: Callable[[Path], object]
    example: Path
    line: str  # the first line starting with this is duplicated / gets an unknown sibling key
    path: str  # the YAML path of that line's key
    subject: str

    def parent(self) -> str:
        return self.path.rpartition(".")[0]


def _scenario_text(text: str) -> str:
    """The shipped scenario with absolute config paths (it is copied away from the repository)."""
    for key in ("site", "twin"):
        text = text.replace(f"\n{key}: config/", f"\n{key}: {ROOT}/config/")
    return text


KINDS = [
    Kind("site", load_site_config, ROOT / "config/site.example.yaml", "  timezone:",
         "site.timezone", "site configuration"),
    Kind("twin", load_twin_config, ROOT / "config/twin.example.yaml", "  dt_s:", "twin.dt_s",
         "twin configuration"),
    Kind("scenario", lambda p: load_scenario(str(p)),
         ROOT / "prosumer_daemon/simulation/scenarios/nov-2021.yaml", "  load_tau_h:",
         "forecasts.load_tau_h", "scenario"),
    Kind("daemon", load_daemon_config, ROOT / "deploy/daemon.example.yaml", "site_id:", "site_id",
         "daemon configuration"),
    Kind("historian", load_historian_mapping, ROOT / "config/historian.example.yaml",
         "  connect_timeout_s:", "connection.connect_timeout_s", "historian mapping"),
    *[Kind(f"points/{p.name}", load_point_map, p, "  protocol:", "device.protocol", "point map")
      for p in sorted((ROOT / "config/points").glob("*.example.yaml"))],
    Kind("identify", load_identify_mapping, HERE / "identify-mapping.example.yaml", "    t_amb_c:",
         "rooms.blg2.t_amb_c", "identification mapping"),
]
IDS = [k.name for k in KINDS]


def _text(kind: Kind) -> str:
    text = kind.example.read_text(encoding="utf-8")
    return _scenario_text(text) if kind.name == "scenario" else text


def _index(lines: list[str], kind: Kind) -> int:
    return next(i for i, line in enumerate(lines) if line.startswith(kind.line))


def _write(tmp_path: Path, kind: Kind, text: str) -> Path:
    path = tmp_path / kind.example.name
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize("kind", KINDS, ids=IDS)
def test_the_unchanged_copy_loads(tmp_path, kind):
    kind.load(_write(tmp_path, kind, _text(kind)))


@pytest.mark.parametrize("kind", KINDS, ids=IDS)
def test_a_duplicate_key_is_refused_naming_file_and_lines(tmp_path, kind):
    lines = _text(kind).splitlines(keepends=True)
    i = _index(lines, kind)
    lines.insert(i + 1, lines[i])  # the same key (and value) once more, on the next line
    path = _write(tmp_path, kind, "".join(lines))
    with pytest.raises(ConfigError) as err:
        kind.load(path)
    first, second = i + 1, i + 2
    where = f"{kind.path} (line {second})"
    message = f"duplicate key (first on line {first}); the last one would win"
    assert err.value.problems == [(where, message)]
    assert str(err.value) == f"{path}: 1 problem in the {kind.subject}:\n  {where}: {message}"


@pytest.mark.parametrize("kind", KINDS, ids=IDS)
def test_an_unknown_key_is_refused_naming_the_key_and_line(tmp_path, kind):
    lines = _text(kind).splitlines(keepends=True)
    i = _index(lines, kind)
    indent = lines[i][: len(lines[i]) - len(lines[i].lstrip())]
    lines.insert(i + 1, f"{indent}colour: red\n")
    path = _write(tmp_path, kind, "".join(lines))
    with pytest.raises(ConfigError) as err:
        kind.load(path)
    key = f"{kind.parent()}.colour" if kind.parent() else "colour"
    [(where, message)] = err.value.problems
    assert where == f"{key} (line {i + 2})"
    assert message.startswith("unknown key") and message.endswith("(got 'red')")
    leaf = kind.path.rpartition(".")[2]
    assert "allowed: " in message and leaf in message  # the keys allowed there are listed
    assert str(err.value).startswith(f"{path}: 1 problem in the {kind.subject}:\n  {where}: ")


@pytest.mark.parametrize("kind", KINDS, ids=IDS)
def test_a_syntax_error_names_file_and_line(tmp_path, kind):
    lines = _text(kind).splitlines(keepends=True)
    i = _index(lines, kind)
    lines.insert(i + 1, "  : [\n")
    path = _write(tmp_path, kind, "".join(lines))
    with pytest.raises(ConfigError) as err:
        kind.load(path)
    [(where, message)] = err.value.problems
    assert where.startswith(f"{path} (line ") and message.startswith("YAML syntax error: ")


@pytest.mark.parametrize("kind", KINDS, ids=IDS)
def test_a_missing_file_is_named(tmp_path, kind):
    path = tmp_path / "nope.yaml"
    with pytest.raises(ConfigError, match="nope.yaml: file not found"):
        kind.load(path)


def test_the_shared_format_with_a_value(tmp_path):
    kind = next(k for k in KINDS if k.name == "daemon")
    text = _text(kind).replace("grace_s: 180", "grace_s: -5")
    path = _write(tmp_path, kind, text)
    line = 1 + next(i for i, s in enumerate(text.splitlines()) if s.startswith("grace_s:"))
    with pytest.raises(ConfigError) as err:
        load_daemon_config(path)
    assert str(err.value) == (f"{path}: 1 problem in the daemon configuration:\n"
                              f"  grace_s (line {line}): Input should be greater than 0 (got -5)")


def test_checks_after_the_schema_are_located_too(tmp_path):
    kind = next(k for k in KINDS if k.name == "scenario")
    text = _text(kind).replace("history_start: 2021-11-01", "history_start: 2021-11-20")
    path = _write(tmp_path, kind, text)
    line = 1 + next(i for i, s in enumerate(text.splitlines()) if s.startswith("history_start:"))
    with pytest.raises(ConfigError) as err:
        load_scenario(str(path))
    assert err.value.problems == [
        (f"history_start (line {line})", "must be before start (2021-11-15) (got '2021-11-20')")]


# --- one strict base ---------------------------------------------------------------------------

SCHEMA_MODULES = [site_module, daemon_module, twin_schema, scenario_module, identify_module,
                  points_module, historian_module]


@pytest.mark.parametrize("module", SCHEMA_MODULES, ids=lambda m: m.__name__)
def test_every_schema_model_is_a_strict_model(module):
    models = [obj for _, obj in inspect.getmembers(module, inspect.isclass)
              if issubclass(obj, BaseModel) and obj.__module__ == module.__name__]
    assert models
    for model in models:
        assert issubclass(model, StrictModel), model
        assert model.model_config.get("extra") == "forbid", model
        assert model.model_config.get("frozen") is True, model
    source = ast.parse(Path(module.__file__).read_text(encoding="utf-8"))
    forbids = [n for n in ast.walk(source) if isinstance(n, ast.keyword) and n.arg == "extra"]
    assert forbids == [], "no private strict base: derive from yamlconfig.StrictModel"


# YAML read outside the shared loader, with why it is still there. Remove an entry once fixed.
KNOWN_GAPS: set[str] = set()


def _yaml_readers() -> set[str]:
    found = set()
    for folder in ("prosumer_daemon", "adapters"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            if rel == "prosumer_daemon/yamlconfig.py":
                continue
            tree = ast.parse(path.read_text(encoding="utf-8"))
            for node in ast.walk(tree):
                if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                        and node.value.id == "yaml"
                        and node.attr in ("safe_load", "load", "full_load", "unsafe_load",
                                          "safe_load_all", "load_all", "compose")):
                    found.add(rel)
    return found


def test_yaml_is_read_only_by_the_shared_loader():
    assert _yaml_readers() - KNOWN_GAPS == set()


def test_the_shared_loader_is_a_base_module():
    tree = ast.parse(Path(yamlconfig.__file__).read_text(encoding="utf-8"))
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    ours = {m for m in imported if m.split(".")[0] in ("prosumer_daemon", "adapters")}
    assert ours <= {"prosumer_daemon.errors"}
