"""Each recipe's ``--help`` lists its own config groups and presets only: the real scripts, run as
subprocesses, over their own conf dirs (conf/online, conf/offline, conf/toy; the shared groups of
conf/shared linked into the recipes that use them)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from conf_dirs import OFFLINE_CONF, ONLINE_CONF, ROOT

from torchrl_atq.recipes.algorithms import ALGORITHMS, ONLINE_ALGORITHMS

pytestmark = pytest.mark.slow  # three interpreter starts with torch, about 6 s each

SCRIPTS = {"online": "atq_sac_online.py", "offline": "atq_sac_offline.py", "toy": "toy.py"}


def _groups(help_text: str) -> dict[str, set[str]]:
    """The ``== Configuration groups ==`` section of a Hydra app's --help: group -> its options."""
    head, sep, rest = help_text.partition("== Configuration groups ==")
    assert sep, f"no '== Configuration groups ==' section in:\n{help_text[:2000]}"
    section = rest.split("== Config ==")[0]
    groups = {}
    for line in section.splitlines()[1:]:  # the first line is Hydra's "Compose your configuration ..."
        name, colon, options = line.partition(":")
        if colon and name.strip() and " " not in name.strip():
            groups[name.strip()] = {o.strip() for o in options.split(",") if o.strip()}
    return groups


@pytest.fixture(scope="module")
def help_groups() -> dict[str, dict[str, set[str]]]:
    """The config groups each recipe's --help lists (the three scripts run side by side)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    procs = {
        recipe: subprocess.Popen(
            [sys.executable, str(ROOT / "sota_scripts" / script), "--help"],
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for recipe, script in SCRIPTS.items()
    }
    out = {}
    for recipe, proc in procs.items():
        text, _ = proc.communicate(timeout=300)
        assert proc.returncode == 0, f"{SCRIPTS[recipe]} --help exited {proc.returncode}:\n{text[-3000:]}"
        out[recipe] = _groups(text)
    return out


def test_online_help_lists_the_online_groups_only(help_groups):
    groups = help_groups["online"]
    assert set(groups) == {"algo", "arm", "env", "estimator", "experiment", "loss"}, groups
    assert groups["algo"] == set(ONLINE_ALGORITHMS), groups["algo"]  # sac, td3, ddpg, ppo, rpo
    assert {"td3", "ppo"} <= groups["algo"] and not {"cql", "dt", "atq", "iql"} & groups["algo"]
    assert {"fig2", "quickstart", "cpu_study_hopper", "reference_ppo_rpo"} <= groups["experiment"]
    assert not {"data_fraction", "cpu_offline_study"} & groups["experiment"], groups["experiment"]
    assert {"halfcheetah", "hopper", "pendulum"} <= groups["env"] and "atq" in groups["estimator"]


def test_offline_help_lists_the_offline_groups_only(help_groups):
    groups = help_groups["offline"]
    assert set(groups) == {"algo", "dataset", "estimator", "experiment"}, groups  # no arm, loss or env group
    assert groups["algo"] == set(ALGORITHMS), groups["algo"]  # atq, sac_n, cql, iql, bc, edac, awac, td3_bc, dt
    assert {"cql", "dt"} <= groups["algo"] and not {"td3", "ppo", "sac"} & groups["algo"]
    assert groups["experiment"] == {"data_fraction", "cpu_offline_study", "cpu_offline_study_medium_replay"}
    assert "halfcheetah_medium" in groups["dataset"] and groups["estimator"] == help_groups["online"]["estimator"]


def test_toy_help_lists_no_recipe_group(help_groups):
    assert help_groups["toy"] == {}, help_groups["toy"]


def test_every_preset_and_algorithm_file_is_in_one_recipe(help_groups):
    """The two recipes' experiment and algo files do not overlap, and the files on disk are the ones listed."""
    on, off = help_groups["online"], help_groups["offline"]
    for group in ("algo", "experiment"):
        assert not on[group] & off[group], (group, on[group] & off[group])
        assert {p.stem for p in (ONLINE_CONF / group).glob("*.yaml")} == on[group]
        assert {p.stem for p in (OFFLINE_CONF / group).glob("*.yaml")} == off[group]
