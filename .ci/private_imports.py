"""CI guard: no module imports another module's ``_private`` names.

Flags, in the packages' own code (not tests):

* ``from pkg.mod import _name`` (a name with one leading underscore; dunders
  such as ``__version__`` are public);
* ``import pkg._mod`` / ``from pkg import _mod`` (a private module from outside its package);
* ``mod._name`` where ``mod`` is a module this file imported;
* ``env.unwrapped._name`` (wrappers and tools use the environment's public API).

A name a second module needs belongs in the public API of the right layer.

    python .ci/private_imports.py [ROOT]     exit 1 and one line per finding
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

PACKAGES = ("navir_avsr", "navir_env", "agents")
SCANNED = PACKAGES + ("bench",)


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _absolute(node: ast.ImportFrom, module: str, is_package: bool) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def findings(path: Path, root: Path) -> list[str]:
    """The private imports of one file, as ``path:line: what``."""
    module = _module_name(path, root)
    is_package = path.name == "__init__.py"
    tree = ast.parse(path.read_text(), filename=str(path))
    out: list[str] = []
    module_aliases: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if any(_private(p) for p in a.name.split(".")[1:]):
                    out.append(f"{path}:{node.lineno}: imports private module {a.name}")
                if a.name.split(".")[0] in PACKAGES:
                    module_aliases.add(a.asname or a.name.split(".")[0])
        elif isinstance(node, ast.ImportFrom):
            source = _absolute(node, module, is_package)
            if source.split(".")[0] not in PACKAGES or source == module:
                continue
            for a in node.names:
                if _private(a.name):
                    out.append(f"{path}:{node.lineno}: imports {source}.{a.name}")
                elif (root / Path(*source.split("."), a.name)).with_suffix(".py").exists() or \
                        (root / Path(*source.split("."), a.name, "__init__.py")).exists():
                    module_aliases.add(a.asname or a.name)
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _private(node.attr) and isinstance(node.value, ast.Name) \
                and node.value.id in module_aliases:
            out.append(f"{path}:{node.lineno}: uses {node.value.id}.{node.attr}")
        elif isinstance(node, ast.Attribute) and _private(node.attr) and isinstance(node.value, ast.Attribute) \
                and node.value.attr == "unwrapped":
            out.append(f"{path}:{node.lineno}: reaches into .unwrapped.{node.attr}")
    return out


def main(argv: list[str]) -> int:
    root = Path(argv[0] if argv else ".").resolve()
    problems = [f for d in SCANNED for p in sorted((root / d).rglob("*.py")) for f in findings(p, root)]
    for line in problems:
        print(line)
    if problems:
        print(f"{len(problems)} private import(s): make the name public in the layer that owns it", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
