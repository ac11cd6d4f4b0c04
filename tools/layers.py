"""Check the layer order of wb_ocp: every import (module-level or inside a function) goes to the same
layer or a lower one. Run ``python tools/layers.py`` (exit 1 and a list on a violation); the test
``tests/test_architecture.py`` runs it too.

Data flows one way -- parameters -> plants -> OCP -> solution -> front ends -> evaluation -> files ->
orchestrator -> plots, demo, CLI -- and nothing downstream reaches back upstream.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent / "wb_ocp"

#: Layers, lowest first: a module may import its own layer and the ones before it.
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    ("core", ("wb_ocp", "wb_ocp.errors", "wb_ocp.validation", "wb_ocp.params", "wb_ocp.kinematics",
              "wb_ocp.command", "wb_ocp.parallel", "wb_ocp.threads", "wb_ocp.numeric")),
    ("plants", ("wb_ocp.plants",)),
    ("ocp", ("wb_ocp.ocp", "wb_ocp.baselines")),
    ("solution", ("wb_ocp.solution",)),
    ("front ends", ("wb_ocp.front_ends",)),
    ("evaluation", ("wb_ocp.analysis",)),
    ("files", ("wb_ocp.io",)),
    ("orchestrator", ("wb_ocp.design", "wb_ocp.cycle", "wb_ocp.sweep", "wb_ocp.identification",
                      "wb_ocp.robustness")),
    ("presentation", ("wb_ocp.plotting", "wb_ocp.demo", "wb_ocp.cli")),
]

#: Imports allowed against the order, each with its reason.
EXCEPTIONS = {
    # a result object's .plot() delegates to the plotting module (ARCHITECTURE.md, python-control habit)
    ("wb_ocp.analysis.sensitivity", "wb_ocp.plotting"),
}


def layer_of(module: str) -> int:
    best, best_len = -1, -1
    for i, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            # the top-level package "wb_ocp" names only itself, not everything below it
            inside = module == p or (p != "wb_ocp" and module.startswith(p + "."))
            if inside and len(p) > best_len:
                best, best_len = i, len(p)
    if best < 0 and module.startswith("wb_ocp."):
        raise SystemExit(f"layers.py: module {module} is in no layer; add it to LAYERS")
    return best


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports(path: Path) -> list[tuple[str, int]]:
    """``(imported module, line)`` of every wb_ocp import in ``path``, relative ones resolved."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names if a.name.startswith("wb_ocp")]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.startswith("wb_ocp"):
                # "from . import x" may name a submodule
                targets = [f"{mod}.{a.name}" if layer_of_safe(f"{mod}.{a.name}") else mod for a in node.names]
                out += [(t, node.lineno) for t in targets]
    return out


def layer_of_safe(module: str) -> bool:
    return (ROOT.parent / (module.replace(".", "/") + ".py")).exists() or \
        (ROOT.parent / module.replace(".", "/") / "__init__.py").exists()


def violations() -> list[str]:
    found = []
    for path in sorted(ROOT.rglob("*.py")):
        src = module_name(path)
        if src == "wb_ocp":  # the top-level package only names the API, loaded lazily
            continue
        for target, line in imports(path):
            if layer_of(target) > layer_of(src) and (src, target) not in EXCEPTIONS and \
                    not any(src.startswith(a + ".") and t == target for a, t in EXCEPTIONS):
                found.append(f"{path.relative_to(ROOT.parent)}:{line}: {src} ({LAYERS[layer_of(src)][0]}) imports "
                             f"{target} ({LAYERS[layer_of(target)][0]})")
    return found


if __name__ == "__main__":
    bad = violations()
    print("\n".join(bad) if bad else f"layer order holds: {' -> '.join(n for n, _ in LAYERS)}")
    sys.exit(1 if bad else 0)
