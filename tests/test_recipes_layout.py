"""The recipes' layout: the old module paths that the docs showed still import, warn and name the new
path, and re-export the same objects as the new modules; and only the config layer (``factories``, the
config checks, the run's lifecycle) reads the Hydra config, the models, losses, update step, evaluation,
algorithms and data taking plain settings."""

from __future__ import annotations

import ast
import importlib
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: the recipes' folders whose modules take plain settings (dicts, numbers, strings), never the config
PLAIN_SETTINGS_DIRS = ("training", "algorithms", "data")

#: old path -> new path (the modules README.md, docs/ and examples/ named before the recipes' folders)
MOVED = {
    "torchrl_atq.recipes.restore": "torchrl_atq.recipes.trained_models",
    "torchrl_atq.recipes.update": "torchrl_atq.recipes.training.update",
    "torchrl_atq.recipes.models": "torchrl_atq.recipes.training.models",
}


@pytest.mark.parametrize("old, new", sorted(MOVED.items()))
def test_an_old_path_imports_warns_and_re_exports_the_new_modules_names(old, new, monkeypatch):
    monkeypatch.delitem(sys.modules, old, raising=False)  # imported before (doctest collection): import afresh
    with pytest.warns(DeprecationWarning, match=f"{old} moved to {new}"):
        shim = importlib.import_module(old)
    target = importlib.import_module(new)
    assert shim.__all__ == target.__all__
    for name in target.__all__:
        assert getattr(shim, name) is getattr(target, name), name


def test_the_docs_import_of_a_trained_policy_loader_still_works(monkeypatch):
    monkeypatch.delitem(sys.modules, "torchrl_atq.recipes.restore", raising=False)
    with pytest.warns(DeprecationWarning, match="torchrl_atq.recipes.trained_models"):
        from torchrl_atq.recipes.restore import load_actor, register_eval_policy  # noqa: F401
    from torchrl_atq.recipes.trained_models import load_actor as new_load_actor

    assert load_actor is new_load_actor


def config_reads(source: str) -> list[str]:
    """The places in a module's ``source`` that read the Hydra config: a parameter, a variable or an
    attribute named ``cfg``, and any import of omegaconf (docstrings, and so their doctests, are not code)."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.arg) and node.arg == "cfg":
            found.append(f"line {node.lineno}: parameter cfg")
        elif isinstance(node, ast.Name) and node.id == "cfg":
            found.append(f"line {node.lineno}: name cfg")
        elif isinstance(node, ast.Attribute) and node.attr == "cfg":
            found.append(f"line {node.lineno}: attribute .cfg")
        elif isinstance(node, ast.Import) and any(a.name.split(".")[0] == "omegaconf" for a in node.names):
            found.append(f"line {node.lineno}: import omegaconf")
        elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "omegaconf":
            found.append(f"line {node.lineno}: import from omegaconf")
    return sorted(found, key=lambda place: int(place.split()[1].rstrip(":")))


def test_config_reads_finds_a_cfg_parameter_name_attribute_and_an_omegaconf_import():
    assert config_reads("def f(cfg):\n    return cfg.algo") == ["line 1: parameter cfg", "line 2: name cfg"]
    assert config_reads("def f(run):\n    return run.cfg") == ["line 2: attribute .cfg"]
    assert config_reads("import omegaconf") == ["line 1: import omegaconf"]
    source = "from omegaconf import DictConfig\n\ndef f(settings: DictConfig):\n    return settings['lr']"
    assert config_reads(source) == ["line 1: import from omegaconf"]
    doctest_only = 'def f(settings):\n    """>>> f(OmegaConf.create({})) # cfg"""\n    return settings["lr"]'
    assert config_reads(doctest_only) == []


def _plain_settings_modules() -> list[Path]:
    recipes = ROOT / "torchrl_atq" / "recipes"
    return sorted(path for folder in PLAIN_SETTINGS_DIRS for path in (recipes / folder).rglob("*.py"))


def test_the_plain_settings_folders_hold_modules():
    names = {path.relative_to(ROOT / "torchrl_atq" / "recipes").as_posix() for path in _plain_settings_modules()}
    assert {"training/models.py", "training/evaluation.py", "algorithms/sac.py", "data/replay.py"} <= names


@pytest.mark.parametrize(
    "path", _plain_settings_modules(), ids=lambda p: p.relative_to(ROOT / "torchrl_atq" / "recipes").as_posix()
)
def test_only_the_config_layer_reads_the_config(path):
    """training/, algorithms/ and data/ receive plain settings from factories.py (the config layer)."""
    reads = config_reads(path.read_text(encoding="utf-8"))
    assert not reads, (
        f"{path.relative_to(ROOT)} reads the Hydra config ({'; '.join(reads)}): read the setting in "
        "torchrl_atq/recipes/factories.py (or the config checks) and pass the plain value on."
    )
