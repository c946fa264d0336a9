"""pytest's collection of the package's doctests (``--doctest-modules``): the deprecated import shims of
moved recipe modules hold no doctests, and importing one warns, so they are not collected (their own
tests import them: tests/test_recipes_layout.py)."""

collect_ignore = [
    "torchrl_atq/recipes/models.py",
    "torchrl_atq/recipes/restore.py",
    "torchrl_atq/recipes/update.py",
]
