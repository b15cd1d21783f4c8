"""The package's top level (its names public and documented) and the import arrows between library, task and recipes."""

from __future__ import annotations

import ast
import inspect
from pathlib import Path

import pytest

import ebnn_rl


@pytest.mark.parametrize("name", ebnn_rl.__all__)
def test_every_exported_name_is_public_and_documented(name):
    value = getattr(ebnn_rl, name)
    home = value.__name__ if inspect.ismodule(value) else value.__module__
    assert home.startswith("ebnn_rl.") and not any(part.startswith("_") for part in home.split("."))
    assert (inspect.getdoc(value) or "").strip(), f"ebnn_rl.{name} has no docstring"


def test_an_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        ebnn_rl.nope  # noqa: B018
    assert "LocalQuadraticQ" in dir(ebnn_rl)


ROOT = Path(__file__).resolve().parents[1]
ENTRY_POINTS = {"recipes.train", "recipes.dqn_ebnn", "recipes.td3_ebnn", "recipes.pretrain_theories",
                "recipes.studies.tuned",
                *(f"recipes.studies.{s}.report"
                  for s in ("fig4", "model_based", "lifelong", "continuous"))}  # fmt: skip
# who may import whom: the library nothing of ours, the task the library, the run both, studies the run
MAY_IMPORT = {
    "ebnn_rl": ("ebnn_rl",),
    "envs": ("ebnn_rl", "envs"),
    "recipes.run": ("ebnn_rl", "envs", "recipes.run", "recipes.theories", "recipes.outputs"),
    "recipes.theories": ("ebnn_rl", "envs", "recipes.outputs"),
    "recipes.studies": ("ebnn_rl", "envs", "recipes"),
    "recipes": ("ebnn_rl", "envs", "recipes"),
}


def imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names |= {node.module, *(f"{node.module}.{a.name}" for a in node.names)}
    return {n for n in names if n.split(".")[0] in ("ebnn_rl", "envs", "recipes")}


def test_the_import_arrows_run_one_way():
    wrong = []
    for path in sorted([*ROOT.glob("ebnn_rl/**/*.py"), *ROOT.glob("envs/**/*.py"), *ROOT.glob("recipes/**/*.py")]):
        module = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
        layer = max((k for k in MAY_IMPORT if module == k or module.startswith(k + ".")), key=len)
        for name in imports(path):
            if not any(name == a or name.startswith(a + ".") for a in MAY_IMPORT[layer]):
                wrong.append(f"{module} imports {name}")
            elif any(name == e or name.startswith(e + ".") for e in ENTRY_POINTS - {module}):
                wrong.append(f"{module} imports the entry point {name}")
    assert not wrong, wrong
