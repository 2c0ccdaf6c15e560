"""The package's layout rules (docs/design.md section 2), checked on the source.

Each layer imports only the layers below it (imports inside functions count too);
no import cycles; no private name (``_x``) used across modules; no module over
600 lines without a reason at its top (a ``Length:`` paragraph in its docstring).
"""
from __future__ import annotations

import ast
from pathlib import Path

from helpers import ROOT

PACKAGE = ROOT / "vlp_sim"
#: Layer of each subpackage; the base modules (vlp_sim/*.py) are 0, the CLI on top.
LAYERS = {"sim": 1, "vlp": 2, "data": 3, "study": 4, "api": 5}
TOP = {"vlp_sim.cli", "vlp_sim.__main__", "vlp_sim.doc_keys"}
MAX_LINES = 600
#: Over the limit and being split by the engineers who own them (issue 11): this
#: list must shrink, never grow; the test fails once an entry no longer needs it.
PENDING_SPLIT: set = set()


def _modules() -> dict:
    mods = {}
    for p in PACKAGE.rglob("*.py"):
        parts = p.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        mods[name] = p
    return mods


MODULES = _modules()


def _layer(mod: str) -> int:
    if mod in TOP:
        return 9
    if mod == "vlp_sim":
        return 8  # the facade: only the top may import it
    parts = mod.split(".")
    return LAYERS.get(parts[1], 0) if len(parts) > 1 else 0


def _imports(name: str, path: Path):
    """(imported module, imported name or None, line) of every vlp_sim import, anywhere in the file."""
    tree = ast.parse(path.read_text())
    pkg = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = ".".join(pkg[: len(pkg) - node.level + 1] + ([node.module] if node.module else [])) \
                if node.level else node.module
            if not base.startswith("vlp_sim"):
                continue
            for a in node.names:
                full = f"{base}.{a.name}"
                yield (full, None, node.lineno) if full in MODULES else (base, a.name, node.lineno)
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("vlp_sim"):
                    yield a.name, None, node.lineno


def _graph() -> dict:
    return {m: {t for t, _, _ in _imports(m, p) if t != m and t in MODULES} for m, p in MODULES.items()}


def test_imports_point_down():
    bad = []
    for m, p in MODULES.items():
        for target, _, line in _imports(m, p):
            if target in MODULES and target != m and not m.startswith(target + ".") \
                    and _layer(target) > _layer(m):
                bad.append(f"{p.relative_to(ROOT)}:{line}: {m} imports {target} (a higher layer)")
    assert not bad, "\n".join(bad)


def test_no_import_cycles():
    g = _graph()
    # A package's __init__ importing its own submodules is not a cycle of layers.
    for m in g:
        g[m] = {t for t in g[m] if not t.startswith(m + ".")}
    cycles = []
    for start in g:
        stack, seen = [(start, [start])], set()
        while stack:
            node, path = stack.pop()
            for nxt in g[node]:
                if nxt == start:
                    cycles.append(" -> ".join(path + [start]))
                elif nxt not in seen:
                    seen.add(nxt)
                    stack.append((nxt, path + [nxt]))
    assert not cycles, "\n".join(sorted(set(cycles)))


def test_no_private_names_across_modules():
    bad = []
    for m, p in MODULES.items():
        for target, name, line in _imports(m, p):
            if name and name.startswith("_") and not name.startswith("__"):
                bad.append(f"{p.relative_to(ROOT)}:{line}: imports {target}.{name}")
        # module._name through an imported module object
        tree = ast.parse(p.read_text())
        aliases = {a.asname or a.name.split(".")[-1] for n in ast.walk(tree)
                   if isinstance(n, (ast.Import, ast.ImportFrom)) for a in n.names
                   if (isinstance(n, ast.ImportFrom) and (n.level or (n.module or "").startswith("vlp_sim")))
                   or (isinstance(n, ast.Import) and a.name.startswith("vlp_sim"))}
        for n in ast.walk(tree):
            if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id in aliases \
                    and n.attr.startswith("_") and not n.attr.startswith("__"):
                bad.append(f"{p.relative_to(ROOT)}:{n.lineno}: uses {n.value.id}.{n.attr}")
    assert not bad, "\n".join(bad)


def test_long_modules_say_why():
    bad, stale = [], []
    for p in sorted(MODULES.values()):
        rel = str(p.relative_to(ROOT))
        n = len(p.read_text().splitlines())
        doc = ast.get_docstring(ast.parse(p.read_text())) or ""
        needs = n > MAX_LINES and "Length:" not in doc
        if rel in PENDING_SPLIT:
            if not needs:
                stale.append(rel)
        elif needs:
            bad.append(f"{rel}: {n} lines and no 'Length:' reason in its docstring")
    assert not bad, "\n".join(bad)
    assert not stale, f"remove from PENDING_SPLIT (no longer over the limit without a reason): {stale}"
