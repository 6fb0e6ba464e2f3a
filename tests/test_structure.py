"""The package's structure: no module reaches into another module's private members."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "siac"
#: Private members of third-party libraries that the code uses on purpose: torch's fused optimizer kernels;
#: tyro's parse-error hook and its events (one-line CLI errors; siac.cli falls back to tyro's own
#: message where they are missing); and Stable-Baselines3's record of where its environments stand
#: (``model._last_obs`` and kin), which siac.anchors.sb3 keeps up to date where the budget cuts a collection
#: phase short, as SB3 would have after storing the step.
THIRD_PARTY_PREFIXES = ("torch._foreach_", "torch._fused_adam_", "tyro._errors", "model._last_obs",
                        "model._last_episode_starts", "model._last_original_obs")
#: A named tuple's public API, underscored so as not to clash with field names.
NAMED_TUPLE_API = {"_fields", "_replace", "_asdict", "_make"}


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def private_uses(source: str) -> list[str]:
    """``X._name`` where X is not ``self`` or ``cls``, and ``from M import _name``, in one module's source."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Attribute) and _private(node.attr) and node.attr not in NAMED_TUPLE_API:
            owner = node.value
            if isinstance(owner, ast.Name) and owner.id in ("self", "cls"):
                continue
            text = f"{ast.unparse(owner)}.{node.attr}"
            if not text.startswith(THIRD_PARTY_PREFIXES):
                found.append(f"line {node.lineno}: {text}")
        elif isinstance(node, ast.ImportFrom):
            found += [f"line {node.lineno}: from {node.module} import {a.name}" for a in node.names
                      if _private(a.name) and not f"{node.module}.{a.name}".startswith(THIRD_PARTY_PREFIXES)]
    return found


def test_no_module_uses_another_modules_private_members():
    violations = {str(path.relative_to(PACKAGE)): uses for path in sorted(PACKAGE.rglob("*.py"))
                  if (uses := private_uses(path.read_text()))}
    assert violations == {}


def test_the_check_sees_a_private_use():
    assert private_uses("def f(agent):\n    agent._warmup(3)\n") == ["line 2: agent._warmup"]
    assert private_uses("from siac.core.rundir import _flatten\n") == ["line 1: from siac.core.rundir import _flatten"]
    assert private_uses("class A:\n    def f(self):\n        return self._x + cls._y\n") == []
