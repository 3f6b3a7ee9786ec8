"""The import layers of ``src/uni6d``: every module imports only from its own layer or the layers
below (README, "Layout"). The modules are parsed (``ast``), none is imported; every ``uni6d``
import counts, at module level or inside a function, absolute or relative."""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

# bottom to top, one line per layer: the top-level modules and packages of uni6d in each
LAYERS: list[tuple[str, ...]] = [
    ("conventions", "files", "_compat"),  # foundations: frames and units, atomic files, old paths
    ("geometry",),  # pure functions over arrays and tensors
    ("structures", "models3d", "metrics", "render", "refine", "viz"),  # typed records, meshes, metrics, drawing
    ("config",),  # typed configs
    ("data",),  # readers, targets, training samples
    ("losses", "models"),  # step-1 and step-2 networks, their losses (rules below)
    ("synth",),  # the synthetic benchmark generator
    ("engine",),  # training only
    ("inference",),  # checkpoints in, detections and poses out
    ("evaluation",),  # the papers' evaluation of a split
    ("apps", "__main__"),  # the command back-ends
]
# arrows the order alone would allow, refused; and the only modules one part may reach in another
REFUSED = {
    ("models", "losses"): "the models import no losses (the loss terms are the engine's)",
    ("engine", "synth"): "the engine trains on the dataset it is given and makes none (apps generate data)",
}
ONLY = {("losses", "models"): ("uni6d.models.pose.output",)}  # the translation codec

LAYER_OF = {name: rank for rank, names in enumerate(LAYERS) for name in names}


@dataclass(frozen=True)
class Arrow:
    """One ``uni6d`` import of a module: where it is and what it reaches."""

    module: str  # the importing module, e.g. "uni6d.engine.seg_task"
    path: str  # its file, relative to the repository
    line: int
    statement: str  # the import as written
    target: str  # the module it reaches, e.g. "uni6d.synth.generate"


def _module_name(path: Path) -> tuple[str, bool]:
    """``src/uni6d/a/b.py`` -> ("uni6d.a.b", False); ``src/uni6d/a/__init__.py`` -> ("uni6d.a", True)."""
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    is_package = parts[-1] == "__init__"
    return ".".join(parts[:-1] if is_package else parts), is_package


def arrows(source: str, module: str, is_package: bool = False, path: str = "", known=frozenset()) -> list[Arrow]:
    """The ``uni6d`` imports of one module's source. ``from a.b import c`` reaches ``a.b.c`` when
    that is one of the ``known`` modules (a submodule), else ``a.b``."""
    package = module.split(".") if is_package else module.split(".")[:-1]
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package[: len(package) - (node.level - 1)]
                base = ".".join(anchor + ([node.module] if node.module else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        statement = ast.get_source_segment(source, node) or ast.unparse(node)
        for target in dict.fromkeys(targets):
            if target == "uni6d" or target.startswith("uni6d."):
                found.append(Arrow(module, path, node.lineno, " ".join(statement.split()), target))
    return found


def _part(module: str) -> str:
    """The top-level module or package of uni6d a module belongs to ("uni6d" for the package itself)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "uni6d"


def violation(arrow: Arrow) -> str | None:
    """Why ``arrow`` breaks the layer order (None when it does not)."""
    source, target = _part(arrow.module), _part(arrow.target)
    if source == target:
        return None
    if target not in LAYER_OF:
        return f"it reaches {target}, which is in no layer"
    if (source, target) in REFUSED:
        return REFUSED[(source, target)]
    allowed = ONLY.get((source, target))
    if allowed is not None and not any(arrow.target == m or arrow.target.startswith(m + ".") for m in allowed):
        return f"{source} may import only {', '.join(allowed)} of {target}"
    if LAYER_OF[target] > LAYER_OF[source]:
        return f"{target} (layer {LAYER_OF[target]}) sits above {source} (layer {LAYER_OF[source]})"
    return None


def _sources() -> list[tuple[Path, str, bool, ast.Module]]:
    out = []
    for path in sorted((SRC / "uni6d").rglob("*.py")):
        module, is_package = _module_name(path)
        out.append((path, module, is_package, ast.parse(path.read_text(encoding="utf-8"))))
    return out


def _checked() -> list[tuple[Path, str, bool]]:
    """The modules the layer order applies to: all but the package ``__init__``s."""
    return [(p, m, pkg) for p, m, pkg, _ in _sources() if not pkg]


def test_every_module_imports_only_its_own_or_lower_layers():
    known = frozenset(m for _, m, _, _ in _sources())
    repo = SRC.parent
    broken = []
    for path, module, is_package in _checked():
        source = path.read_text(encoding="utf-8")
        for arrow in arrows(source, module, is_package, str(path.relative_to(repo)), known):
            why = violation(arrow)
            if why:
                broken.append(f"{arrow.path}:{arrow.line} ({arrow.module}): {arrow.statement} -- {why}")
    assert not broken, "imports against the layer order:\n" + "\n".join(broken)


def test_every_module_is_in_a_layer():
    missing = sorted({_part(module) for _, module, _ in _checked()} - set(LAYER_OF))
    assert not missing, f"modules of uni6d in no layer of LAYERS (tests/test_layers.py): {missing}"


def test_the_old_module_paths_have_no_files():
    # uni6d._compat aliases them at import time: no stub file stands in the layout
    from uni6d._compat import MOVED_MODULES

    files = {m for _, m, _, _ in _sources()}
    assert "uni6d.cli" in MOVED_MODULES and not set(MOVED_MODULES) & files
    assert set(MOVED_MODULES.values()) <= files


@pytest.mark.parametrize(
    "module, source, refused",
    [
        # absolute, inside a function: engine -> synth (the trainer making data)
        ("uni6d.engine.seg_task", "def f():\n    from uni6d.synth.generate import generate_dataset\n", True),
        ("uni6d.engine.seg_task", "import uni6d.inference.seg\n", True),
        ("uni6d.engine.seg_task", "from uni6d.data.compose import MixedDataset\n", False),
        # relative: from .. resolves against the module's package
        ("uni6d.engine.train", "from ..evaluation import pose\n", True),
        ("uni6d.engine.train", "from .checkpoint import save_checkpoint\n", False),
        ("uni6d.inference.pose", "from ..engine.checkpoint import load_checkpoint\n", False),
        # the rules inside the models / losses layer
        ("uni6d.models.pose.output", "from uni6d.losses.pose import rt_loss\n", True),
        ("uni6d.losses.pose", "from uni6d.models.pose.output import decode_translation\n", False),
        ("uni6d.losses.pose", "from uni6d.models.pose import output\n", False),
        ("uni6d.losses.pose", "from uni6d.models.pose.network import PoseNet\n", True),
        ("uni6d.geometry.camera", "from uni6d import structures\n", True),
        ("uni6d.apps.cli", "from uni6d.evaluation.pose import evaluate_checkpoint\n", False),
    ],
)
def test_the_checker_refuses_what_it_should(module, source, refused):
    known = frozenset(
        {"uni6d.models.pose.output", "uni6d.evaluation.pose", "uni6d.engine.checkpoint", "uni6d.structures"}
    )
    found = arrows(source, module, known=known)
    assert len(found) == 1
    assert (violation(found[0]) is not None) == refused, (found[0], violation(found[0]))
    assert found[0].line == source.count("\n", 0, source.index("import")) + 1
