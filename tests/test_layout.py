"""The package's layout: imports run one way down the layers, no stage imports a later stage,
and DESIGN.md's module table lists exactly the modules there are."""

from __future__ import annotations

import ast
import re
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "drprep_torch"

#: Layers from the top; a module may import its own layer's modules and any below its own.
#: Training reads XML scenes through the importer (for their geometry hash), so it sits above.
LAYERS = {
    "orchestration": 5,  # cli, run, fit_run, pipeline, report: chain the stages, write outputs
    "training": 4,
    "importers": 3,
    "stages": 2,
    "tracing": 1,
    "floor": 0,  # the data model and the helpers every layer uses
}
ORCHESTRATION = {"cli", "cli_arguments", "run", "fit_run", "pipeline", "report"}

#: The pipeline's stages in the order it runs them; every other module of ``stages/`` is a
#: helper, which may import helpers but no stage.
STAGE_ORDER = [
    "formation",
    "mixed_pixels",
    "noise",
    "denoising",
    "view_detail",
    "mixed_reconstruction",
    "selection",
]


def _modules() -> dict[str, Path]:
    """``"stages.noise"``-style names of every module of the package but its ``__init__``s."""
    found = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        relative = path.relative_to(PACKAGE).with_suffix("")
        if relative.name != "__init__":
            found[".".join(relative.parts)] = path
    return found


def _layer(module: str) -> int:
    head = module.split(".")[0]
    if head in ("stages", "tracing", "training", "importers"):
        return LAYERS[head]
    return LAYERS["orchestration"] if module in ORCHESTRATION else LAYERS["floor"]


def _imports(module: str, path: Path) -> set[str]:
    """The package's modules that ``module`` imports (relative and absolute, at any depth,
    including imports inside functions); the package root itself is left out."""
    package = module.split(".")[:-1]
    known = set(_modules())
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
            elif node.module and node.module.split(".")[0] == "drprep_torch":
                base = []
            else:
                continue
            parts = [*base, *(node.module.split(".") if node.module else [])]
            if parts and parts[0] == "drprep_torch":
                parts = parts[1:]
            target = ".".join(parts)
            for alias in node.names:
                name = f"{target}.{alias.name}" if target else alias.name
                if name in known:
                    found.add(name)  # ``from . import neighbour_kernels``
                elif target in known:
                    found.add(target)
        elif isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                if parts[0] == "drprep_torch" and ".".join(parts[1:]) in known:
                    found.add(".".join(parts[1:]))
    found.discard(module)
    return found


def _graph() -> dict[str, set[str]]:
    return {module: _imports(module, path) for module, path in _modules().items()}


def test_the_import_parser_reads_every_form_of_import():
    graph = _graph()
    assert "stages.neighbour_kernels" in graph["stages.noise"]  # from .neighbour_kernels import
    assert "stages.filter_kernels" in graph["stages.image_filters"]  # from . import x
    assert "tracing.raytracing" in graph["stages.formation"]  # from ..tracing.raytracing
    assert "stages.formation_kernels" in graph["stages.kernel_cache"]  # inside a function
    assert "projection" in graph["stages.view_sample_kernels"]  # from ..projection import


def test_imports_run_down_the_layers():
    upward = [
        f"{module} -> {target}"
        for module, targets in _graph().items()
        for target in targets
        if _layer(target) > _layer(module)
    ]
    assert upward == []


def test_no_stage_imports_a_later_stage_and_no_helper_imports_a_stage():
    rank = {f"stages.{name}": i for i, name in enumerate(STAGE_ORDER)}
    wrong = []
    for module, targets in _graph().items():
        if not module.startswith("stages."):
            continue
        for target in targets & rank.keys():
            if module not in rank or rank[target] >= rank[module]:
                wrong.append(f"{module} -> {target}")
    assert wrong == []


def test_every_stage_named_in_the_order_exists():
    assert {f"stages.{name}" for name in STAGE_ORDER} <= set(_modules())


def test_the_design_notes_module_table_lists_exactly_the_modules():
    text = (PACKAGE / "DESIGN.md").read_text()
    listed = re.findall(r"^\| `([\w/]+\.py)` \|", text, flags=re.M)
    assert len(listed) == len(set(listed)), "a module is listed twice"
    files = {str(path.relative_to(PACKAGE)) for path in _modules().values()}
    assert set(listed) == files
