"""The layering rules, checked on the source (every import statement, lazy ones included).

- ``drivers/`` and ``sim/`` are leaves: neither imports the other nor ``rig``.
- Inside ``rig/``: the commands (and ``rig.cli``) are on top and nothing below imports them;
  the analysis does not drive sessions or runs; the recording package imports neither the run
  engine nor rerun; rerun lives in ``rig.view`` alone; sessions know nothing of plans, runs,
  recordings or views; plans are pure (config and messages only).

Each rule is a forbidden prefix list for a package; a test at the end checks that every rule
still names modules that exist, so a rename cannot leave a rule checking nothing.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# package (or module) prefix -> module prefixes it must not import
FORBIDDEN: dict[str, tuple[str, ...]] = {
    "drivers": ("rig", "sim"),
    "sim": ("rig", "drivers"),
    "rig.errors": ("rig.", "drivers", "sim"),
    "rig.values": ("rig.", "drivers", "sim"),
    "rig.signals": ("rig.", "drivers", "sim"),
    "rig.output": ("rig.config", "rig.session", "rig.run", "rig.plans", "rig.recording",
                   "rig.view", "rig.analysis", "rig.commands", "rig.cli", "drivers", "sim"),
    "rig.config": ("rig.session", "rig.run", "rig.plans", "rig.recording", "rig.view",
                   "rig.commands", "rig.cli", "rerun"),
    "rig.session": ("rig.run", "rig.plans", "rig.recording", "rig.view", "rig.analysis",
                    "rig.commands", "rig.cli", "rerun"),
    "rig.plans": ("rig.session", "rig.run", "rig.recording", "rig.view", "rig.analysis",
                  "rig.commands", "rig.cli", "drivers", "rerun"),
    "rig.recording": ("rig.run", "rig.plans", "rig.view", "rig.analysis", "rig.commands",
                      "rig.cli", "rerun"),
    "rig.analysis": ("rig.session", "rig.run", "rig.plans", "rig.view", "rig.commands",
                     "rig.cli", "rerun"),
    "rig.view": ("rig.run", "rig.plans", "rig.session", "rig.commands", "rig.cli"),
    "rig.run": ("rig.commands", "rig.cli", "rig.view", "rerun"),
    "rig.sweep": ("rig.session", "rig.run", "rig.plans", "rig.recording", "rig.view",
                  "rig.analysis", "rig.commands", "rig.cli", "drivers", "rerun"),
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> list[tuple[int, str]]:
    """Every module an import statement in ``path`` names (relative imports resolved)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    here = _module_name(path).split(".")
    is_pkg = path.name == "__init__.py"
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.extend((node.lineno, alias.name) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here if is_pkg else here[:-1]
                base = base[: len(base) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            found.append((node.lineno, module))
            # ``from rig import session`` imports rig.session
            found.extend((node.lineno, f"{module}.{alias.name}") for alias in node.names)
    return found


def _sources() -> list[Path]:
    return sorted(p for top in ("rig", "drivers", "sim") for p in (ROOT / top).rglob("*.py"))


def _matches(module: str, prefix: str) -> bool:
    if prefix.endswith("."):
        return module.startswith(prefix)
    return module == prefix or module.startswith(prefix + ".")


def _rule_for(module: str) -> tuple[str, tuple[str, ...]] | None:
    best = None
    for owner, banned in FORBIDDEN.items():
        if _matches(module, owner) and (best is None or len(owner) > len(best[0])):
            best = (owner, banned)
    return best


def violations() -> list[str]:
    out = []
    for path in _sources():
        module = _module_name(path)
        rule = _rule_for(module)
        if rule is None:
            continue
        owner, banned = rule
        for line, imported in _imports(path):
            for prefix in banned:
                if _matches(imported, prefix) and not _matches(imported, module):
                    out.append(f"{path.relative_to(ROOT)}:{line}: {owner} imports {imported} "
                               f"(forbidden: {prefix})")
    return out


def test_the_layering_rules_hold():
    found = violations()
    assert not found, "layering broken:\n" + "\n".join(found)


@pytest.mark.parametrize("owner", sorted(FORBIDDEN))
def test_every_rule_names_a_real_package(owner):
    names = {_module_name(p) for p in _sources()}
    assert any(_matches(n, owner) for n in names), f"rule for {owner} checks nothing"


def test_the_checker_catches_a_violation(tmp_path, monkeypatch):
    """A leaf that imports rig, and a recording module that imports rerun, are both caught."""
    fake = tmp_path / "root"
    for rel, text in {
        "drivers/__init__.py": "",
        "drivers/bad.py": "def f():\n    from rig.session import core\n",
        "sim/__init__.py": "",
        "rig/__init__.py": "",
        "rig/recording/__init__.py": "",
        "rig/recording/bad.py": "import rerun as rr\nfrom ..run import engine\n",
    }.items():
        (fake / rel).parent.mkdir(parents=True, exist_ok=True)
        (fake / rel).write_text(text)
    monkeypatch.setattr(__import__(__name__), "ROOT", fake, raising=False)
    monkeypatch.setitem(globals(), "ROOT", fake)
    found = violations()
    assert any("drivers/bad.py:2" in v and "rig.session" in v for v in found), found
    assert any("rig/recording/bad.py:1" in v and "rerun" in v for v in found), found
    assert any("rig/recording/bad.py:2" in v and "rig.run" in v for v in found), found
