"""The recipes' old module paths that the docs showed still import, warn and name the new path, and
re-export the same objects as the new modules."""

from __future__ import annotations

import importlib
import sys

import pytest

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
