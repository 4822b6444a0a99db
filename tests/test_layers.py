"""The layering of ``wat`` that docs/architecture.md states, checked on the source's import statements.

Every module of a layer may import only from strictly lower layers (and from its own subpackage);
the test reads the ``import`` statements with ``ast``, so a lazy import inside a function counts too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "wat"

LAYERS = [
    {"wat.types", "wat.files", "wat.rng", "wat.errors"},  # leaves
    {"wat.losses", "wat.metrics", "wat.tracking", "wat.readers", "wat.precision"},
    {"wat.config", "wat.data"},
    {"wat.models"},
    {"wat.train"},
    {"wat.eval_classifier"},
    {"wat.evaluate"},
    {"wat.run", "wat.oracle", "wat.build_evaluator"},
]
RANK = {unit: i for i, layer in enumerate(LAYERS) for unit in layer}


def unit_of(module: str) -> str:
    """``wat.data.loading`` -> ``wat.data``; ``wat.losses`` -> ``wat.losses``."""
    return ".".join(module.split(".")[:2])


def imports(path: Path) -> set[str]:
    """The ``wat`` modules ``path`` imports (``from wat import losses`` counts as ``wat.losses``)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            if node.module == "wat":
                out.update(f"wat.{a.name}" for a in node.names)
            elif node.module.startswith("wat."):
                out.add(node.module)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("wat."))
    return out


def modules() -> list[tuple[str, Path]]:
    return [(".".join(p.relative_to(ROOT.parent).with_suffix("").parts).removesuffix(".__init__"), p)
            for p in sorted(ROOT.rglob("*.py"))]


def test_every_unit_has_a_layer() -> None:
    units = {unit_of(m) for m, _ in modules() if m != "wat"}
    assert units == set(RANK), f"add {sorted(units - set(RANK))} to LAYERS (and to docs/architecture.md)"


@pytest.mark.parametrize(("module", "path"), modules(), ids=[m for m, _ in modules()])
def test_imports_go_down_the_layers(module: str, path: Path) -> None:
    if module == "wat":
        return
    own = unit_of(module)
    up = sorted(d for d in imports(path) if unit_of(d) != own and RANK[unit_of(d)] >= RANK[own])
    assert not up, f"{module} (layer {RANK[own]}) imports {up}, which are not below it"


def test_the_check_sees_a_violation(tmp_path: Path) -> None:
    """The import reader finds what an upward import would look like (so the check above is not vacuous)."""
    f = tmp_path / "m.py"
    f.write_text("from wat import losses\n\ndef g():\n    from wat.run import run\n    import wat.data.loading\n")
    assert imports(f) == {"wat.losses", "wat.run", "wat.data.loading"}
