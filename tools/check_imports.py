"""Architecture check: the layers of ``prosumer_daemon`` and the ``adapters`` boundary.

Every ``*.py`` under ``prosumer_daemon/`` and ``adapters/`` is parsed (never executed) and every
import anywhere in its syntax tree is judged: module level, inside functions (lazy imports),
under ``if TYPE_CHECKING:``, and ``importlib.import_module("...")`` / ``__import__("...")`` with
a literal name. Relative imports are resolved against the importing module's package, and
``from pkg import name`` is judged as ``pkg.name`` when that names a module of the tree (or an
entry of the table), otherwise as ``pkg``.

The layer table ``LAYERS`` (below), lowest rank first::

    rank  layer(s)                               modules
    0     base                                   prosumer_daemon (its __init__ only), .errors,
                                                 .yamlconfig
    1     domain                                 prosumer_daemon.domain
    2     ports                                  prosumer_daemon.ports
    3     models                                 prosumer_daemon.models
    4     config                                 prosumer_daemon.config
    5     optimization | forecasting | identification
    6     control | flex
    7     runtime
    8     simulation
    9     fleet                                  prosumer_daemon.fleet (it runs simulation
                                                 experiments on Dask; the app hands it the
                                                 field devices, so it needs no adapters)
    10    app                                    prosumer_daemon.app (module or package), .cli,
                                                 .preflight, .bench

Rules:

* A module may import its own layer and any layer of a LOWER rank. A higher rank is an upward
  offence; another layer of the same rank (optimization -> forecasting, control -> flex) is a
  sideways offence. A table entry covers the module and everything below it (subpackages inherit:
  ``prosumer_daemon.simulation.twin.*`` is ``simulation``), except the bare package name
  ``prosumer_daemon``, which covers only its ``__init__``. The most specific entry wins.
* ``ports`` sits directly above ``domain`` rather than inside ``base``: it imports domain types,
  so it may import only ``domain`` and ``base``, and every layer above ``domain`` may import it.
* ``adapters`` (including ``adapters/sim``) may import only itself, third-party libraries and
  ``ADAPTERS_MAY_IMPORT`` (each entry with its submodules, except the bare ``prosumer_daemon``).
* Only the layers in ``MAY_IMPORT_ADAPTERS`` (the ``app`` layer: app, cli, preflight, bench) may
  import ``adapters``.
* A module of ``prosumer_daemon`` that is in no layer is itself an offence: add it to the table.

Usage: python tools/check_imports.py [ROOT]
Prints one line per offence, ``path:line: <module> imports <name> (<layer> may not import
<layer>)``, and exits 1; exits 0 when there is none. ROOT defaults to the repository.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

CORE = "prosumer_daemon"
ADAPTERS = "adapters"

# The layer table: one dict per rank, lowest first; each maps a layer name to its modules.
# Layers sharing a rank are siblings and may not import each other.
LAYERS: tuple[dict[str, tuple[str, ...]], ...] = (
    {"base": (CORE, f"{CORE}.errors", f"{CORE}.yamlconfig")},
    {"domain": (f"{CORE}.domain",)},
    {"ports": (f"{CORE}.ports",)},
    {"models": (f"{CORE}.models",)},
    {"config": (f"{CORE}.config",)},
    {"optimization": (f"{CORE}.optimization",),
     "forecasting": (f"{CORE}.forecasting",),
     "identification": (f"{CORE}.identification",)},
    {"control": (f"{CORE}.control",),
     "flex": (f"{CORE}.flex",)},
    {"runtime": (f"{CORE}.runtime",)},
    {"simulation": (f"{CORE}.simulation",)},
    {"fleet": (f"{CORE}.fleet",)},
    {"app": (f"{CORE}.app", f"{CORE}.cli", f"{CORE}.preflight", f"{CORE}.bench")},
)

# What adapters (all of them, adapters/sim included) may import from prosumer_daemon.
ADAPTERS_MAY_IMPORT = (CORE, f"{CORE}.ports", f"{CORE}.domain", f"{CORE}.errors",
                       f"{CORE}.yamlconfig", f"{CORE}.flex.messages", f"{CORE}.flex.wire")

# The layers that may import adapters (the composition root and the pre-flight check).
MAY_IMPORT_ADAPTERS = frozenset({"app"})

# Layer name -> rank, and the (entry, layer) pairs most specific first.
RANK = {layer: rank for rank, layers in enumerate(LAYERS) for layer in layers}
_ENTRIES = sorted(((entry, layer) for layers in LAYERS for layer, entries in layers.items()
                   for entry in entries), key=lambda e: -e[0].count("."))
_NAMED = {entry for entry, _ in _ENTRIES} | {ADAPTERS}


def covers(entry: str, name: str) -> bool:
    """``entry`` covers ``name`` and its submodules; a bare package name covers only itself."""
    return name == entry or ("." in entry and name.startswith(entry + "."))


def layer_of(name: str) -> str | None:
    """The layer of dotted module ``name`` (``adapters`` for the adapters package), else None."""
    if name == ADAPTERS or name.startswith(ADAPTERS + "."):
        return ADAPTERS
    for entry, layer in _ENTRIES:
        if covers(entry, name):
            return layer
    return None


def module_name(rel: Path) -> str:
    """Dotted module name of a file path relative to the root (a package is its ``__init__``)."""
    parts = list(rel.with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def verdict(importer: str, target: str) -> str | None:
    """Why ``importer`` may not import ``target`` (``<layer> may not import <layer>``), or None."""
    src, dst = layer_of(importer), layer_of(target)
    if dst is None:                                     # third-party, stdlib, tests, ... or a gap
        return f"{target} is in no layer" if target.startswith(CORE + ".") else None
    if src is None or src == dst:
        return None
    if src == ADAPTERS:
        allowed = any(covers(entry, target) for entry in ADAPTERS_MAY_IMPORT)
    elif dst == ADAPTERS:
        allowed = src in MAY_IMPORT_ADAPTERS
    else:
        allowed = RANK[dst] < RANK[src]
    return None if allowed else f"{src} may not import {dst}"


def _absolute(node: ast.ImportFrom, package: str) -> str | None:
    """The absolute module of ``from ... import``; None for a relative import beyond the root."""
    if node.level == 0:
        return node.module
    parts = package.split(".") if package else []
    if node.level - 1 > len(parts) - 1:
        return None
    base = parts[: len(parts) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imported_names(tree: ast.AST, package: str, known: set[str]) -> list[tuple[int, str]]:
    """(line, absolute module) for every import in the whole tree, in source order."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            module = _absolute(node, package)
            if module is None:
                continue
            for alias in node.names:
                sub = f"{module}.{alias.name}"
                found.append((node.lineno, sub if sub in known or sub in _NAMED else module))
        elif isinstance(node, ast.Call) and _is_dynamic_import(node.func) and node.args:
            arg = node.args[0]
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str) \
                    and not arg.value.startswith("."):
                found.append((node.lineno, arg.value))
    return sorted(set(found))


def _is_dynamic_import(func: ast.expr) -> bool:
    """``importlib.import_module``, a bare ``import_module`` or ``__import__``."""
    if isinstance(func, ast.Name):
        return func.id in ("import_module", "__import__")
    return (isinstance(func, ast.Attribute) and func.attr == "import_module"
            and isinstance(func.value, ast.Name) and func.value.id == "importlib")


def offences(root: Path) -> list[str]:
    """One line per offence under ``root`` (which holds ``prosumer_daemon/`` and ``adapters/``)."""
    files = sorted(p for top in (CORE, ADAPTERS) if (root / top).is_dir()
                   for p in (root / top).rglob("*.py"))
    rels = [p.relative_to(root) for p in files]
    known = {module_name(rel) for rel in rels}
    found = []
    for path, rel in zip(files, rels, strict=True):
        shown = rel.as_posix()
        module = module_name(rel)
        if layer_of(module) is None:
            found.append(f"{shown}:1: {module} is in no layer (add it to LAYERS)")
            continue
        try:
            tree = ast.parse(path.read_text(encoding="utf-8"), filename=shown)
        except SyntaxError as exc:
            found.append(f"{shown}:{exc.lineno or 1}: cannot parse ({exc.msg})")
            continue
        package = module if rel.name == "__init__.py" else module.rpartition(".")[0]
        for line, target in imported_names(tree, package, known):
            why = verdict(module, target)
            if why:
                found.append(f"{shown}:{line}: {module} imports {target} ({why})")
    return found


def main(argv: list[str]) -> int:
    root = Path(argv[1]) if len(argv) > 1 else Path(__file__).resolve().parents[1]
    bad = offences(root)
    for line in bad:
        print(line)
    if not bad:
        print("import layers OK")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
