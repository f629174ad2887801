"""Architecture check: ``prosumer_daemon`` may import ``adapters`` only in its composition root
(``prosumer_daemon/app.py`` and the pre-flight check ``prosumer_daemon/preflight.py``, which
builds the same adapters read-only). Parses every module's AST (no imports are executed).

Usage: python tools/check_imports.py [ROOT]   (exit 1 and one line per offence on failure)
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ALLOWED = {Path("prosumer_daemon/app.py"), Path("prosumer_daemon/preflight.py")}


def offences(root: Path) -> list[str]:
    found = []
    for path in sorted((root / "prosumer_daemon").rglob("*.py")):
        rel = path.relative_to(root)
        if rel in ALLOWED:
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(rel))
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for name in names:
                if name == "adapters" or name.startswith("adapters."):
                    found.append(f"{rel}:{node.lineno}: imports {name} "
                                 "(only app.py and preflight.py may)")
    return found


def main(argv: list[str]) -> int:
    root = Path(argv[1]) if len(argv) > 1 else Path(__file__).resolve().parents[1]
    bad = offences(root)
    for line in bad:
        print(line)
    if not bad:
        print("import boundary OK: prosumer_daemon imports adapters only in app.py, preflight.py")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
