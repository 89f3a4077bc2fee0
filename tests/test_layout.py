"""The house by stages: folders that are stages, each importing only the stages before it,
pipeline/ free of torch and model/, and no two modules of one name."""

from __future__ import annotations

import ast
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

#: The pipeline's folders and what each may import besides itself and the top level (the shared
#: vocabulary: config, errors, geometry, frames, kinematics, which import no stage).
ALLOWED = {
    "infra": set(),
    "maps": set(),
    "staging": {"infra", "maps"},
    "sampling": {"infra", "maps"},
    "views": {"infra", "maps", "sampling"},
    "simulate": {"infra", "maps", "staging"},
}
#: The model side in import order: a unit (a folder, or a module of the top level) imports only
#: units of its rank or lower. Configs, data and the finite checks first; demo.py, the whole tool,
#: last.
MODEL_RANK = {"batch": 0, "config": 0, "data": 0, "finite": 0, "layers": 1, "starnet": 2, "joint": 2, "baselines": 3,
              "registry": 4, "run": 4, "inference": 5, "training": 6, "demo": 7}


def _modules(side: str) -> dict[str, Path]:
    return {".".join(p.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__"): p
            for p in (REPO / side).rglob("*.py")}


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names |= {f"{node.module}.{a.name}" for a in node.names} | {node.module}
    return names


def _folder(module: str) -> str:
    """'pipeline.staging' for pipeline.staging.prepare and pipeline.staging.datasets.ind; '' for the top."""
    side, *rest = module.split(".")
    return rest[0] if len(rest) > 1 and (REPO / side / rest[0]).is_dir() else ""


def test_pipeline_never_imports_torch_or_the_model() -> None:
    for module, path in _modules("pipeline").items():
        bad = sorted(n for n in _imports(path) if n.split(".")[0] in ("torch", "model"))
        assert not bad, f"{module} imports {bad}"


def test_each_pipeline_stage_imports_only_the_stages_before_it() -> None:
    for module, path in _modules("pipeline").items():
        own = _folder(module)
        if not own:  # the shared vocabulary imports no stage
            stages = {_folder(n) for n in _imports(path) if n.startswith("pipeline.")} - {""}
            assert not stages, f"{module} (the shared vocabulary) imports the stages {stages}"
            continue
        used = {_folder(n) for n in _imports(path) if n.startswith("pipeline.")} - {"", own}
        assert used <= ALLOWED[own], f"{module} imports the stages {used - ALLOWED[own]}"


def _model_unit(module: str) -> str:
    return module.split(".")[1]


def test_each_model_unit_imports_only_what_comes_before_it() -> None:
    for module, path in _modules("model").items():
        if module == "model":
            continue
        rank = MODEL_RANK[_model_unit(module)]
        later = sorted(n for n in _imports(path) if n.startswith("model.") and MODEL_RANK[_model_unit(n)] > rank)
        assert not later, f"{module} imports {later}, which come after it"


def test_no_folder_is_a_heap_and_no_two_modules_share_a_name() -> None:
    for side in ("pipeline", "model"):
        for folder in [REPO / side, *(p for p in (REPO / side).rglob("*") if p.is_dir() and p.name != "__pycache__")]:
            modules = [p for p in folder.glob("*.py") if p.name != "__init__.py"]
            assert len(modules) <= 12, f"{folder.relative_to(REPO)} holds {len(modules)} modules"
    names = Counter(p.name for side in ("pipeline", "model") for p in (REPO / side).rglob("*.py")
                    if p.name not in ("__init__.py", "config.py"))  # config.py: one per side, by design
    assert not [n for n, c in names.items() if c > 1], names.most_common(3)
