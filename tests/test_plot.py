"""sota_scripts/plot.py on run directories written here (config.yaml + CSV logs, as the recipes
write them): grouping by every differing setting, duplicate seeds, units, single-point runs."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import yaml

from torchrl_atq.analysis import curves

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def plot():
    spec = importlib.util.spec_from_file_location("plot", ROOT / "sota_scripts" / "plot.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def make_run(root: Path, name: str, config: dict, scalars: dict[str, list[tuple[int, float]]]) -> Path:
    run = root / name
    (run / "logs" / "scalars").mkdir(parents=True)
    (run / "config.yaml").write_text(yaml.safe_dump(config))
    for metric, rows in scalars.items():
        (run / "logs" / "scalars" / f"{metric}.csv").write_text("".join(f"{s},{v}\n" for s, v in rows))
    return run


def online(kind, seed, *, base_level="adaptive", cells=64, frames=1000):
    return {
        "seed": seed,
        "env": {"name": "Pendulum-v1"},
        "collector": {"total_frames": frames},
        "estimator": {"kind": kind, "base_level": base_level},
        "network": {"num_cells": cells},
        "eval": {"episodes": 5},
        "logger": {"backend": "csv"},
        "device": None,
    }


def offline(kind, seed, *, dataset="hc-medium", fraction=1.0, num_updates=100):
    return {
        "seed": seed,
        "env": {"name": "HalfCheetah-v5"},
        "dataset": {"name": dataset, "fraction": fraction},
        "estimator": {"kind": kind, "base_level": "adaptive"},
        "optim": {"num_updates": num_updates},
    }


def rows(summary_md: str) -> list[list[str]]:
    return [[c.strip() for c in line.strip("|").split("|")] for line in summary_md.splitlines()[2:]]


def test_groups_by_every_setting_that_differs(plot, tmp_path):
    ret = [(500, -800.0), (1000, -300.0)]
    make_run(tmp_path, "a0", online("atq", 0), {"eval_return": ret})
    make_run(tmp_path, "a1", online("atq", 1, frames=2000), {"eval_return": ret})  # length: not a setting
    make_run(tmp_path, "a0_big", online("atq", 0, cells=256), {"eval_return": ret})
    make_run(tmp_path, "s0", online("sac", 0, base_level=0), {"eval_return": ret})
    side = online("atq", 2)
    side["collector"]["num_envs"] = 4  # resumable, but another run: its own group
    side["eval"]["num_envs"] = 5  # the evaluation: not a setting
    make_run(tmp_path, "a2_side", side, {"eval_return": ret})
    out = tmp_path / "fig"
    assert plot.main([str(tmp_path), "--out", str(out)]) == 0
    table = rows((out / "summary.md").read_text())
    got = {(r[1], r[2], r[-1]) for r in table}
    assert got == {
        ("atq", "2", "collector.num_envs=None, estimator.base_level=adaptive, network.num_cells=64"),
        ("atq", "1", "collector.num_envs=None, estimator.base_level=adaptive, network.num_cells=256"),
        ("sac", "1", "collector.num_envs=None, estimator.base_level=0, network.num_cells=64"),
        ("atq", "1", "collector.num_envs=4, estimator.base_level=adaptive, network.num_cells=64"),
    }
    assert all(r[-2] == "frames" for r in table)


def test_offline_runs_on_other_data_are_not_seeds_and_their_axis_is_updates(plot, tmp_path):
    """The defect seen: three seed-0 runs on different datasets / fractions shown as '3 seeds'."""
    one_point = {"eval_normalized_score": [(100, 2.5)]}
    make_run(tmp_path, "full", offline("atq", 0), one_point)
    make_run(tmp_path, "tenth", offline("atq", 0, fraction=0.1), one_point)
    make_run(tmp_path, "replay", offline("atq", 0, dataset="hc-medium-replay"), one_point)
    runs = curves.load_runs([str(tmp_path)])
    groups = curves.group_runs(runs)
    assert sorted(len(v) for v in groups.values()) == [1, 1, 1]
    panels = curves.plot_metric(groups, "eval/normalized_score", tmp_path / "r.png", "score", "score")
    assert [p["xlabel"] for p in panels] == ["updates"]
    labels = [label for label, _ in panels[0]["curves"]]
    assert "atq dataset.fraction=0.1, dataset.name=hc-medium (1 seeds)" in labels
    assert {marker for _, marker in panels[0]["curves"]} == {"o"}  # one point per run: markers, not lines
    assert (tmp_path / "r.png").stat().st_size > 5000


def test_online_and_offline_runs_get_their_own_panels(plot, tmp_path):
    make_run(tmp_path, "on", online("atq", 0), {"eval_return": [(500, 1.0), (1000, 2.0)]})
    make_run(tmp_path, "off", offline("atq", 0), {"eval_return": [(50, 1.0), (100, 2.0)]})
    runs = curves.load_runs([str(tmp_path)])
    panels = curves.plot_metric(curves.group_runs(runs), "eval/return", tmp_path / "r.png", "return", "return")
    assert sorted((p["title"].split(":")[0], p["xlabel"]) for p in panels) == [
        ("HalfCheetah-v5", "updates"),
        ("Pendulum-v1", "frames"),
    ]
    assert all(marker in (None, "None", "") for p in panels for _, marker in p["curves"])  # lines


def test_duplicate_seeds_are_refused_with_the_runs_named(plot, tmp_path):
    make_run(tmp_path, "first", online("atq", 0), {"eval_return": [(1000, 1.0)]})
    make_run(tmp_path, "again", online("atq", 0) | {"eval": {"episodes": 10}}, {"eval_return": [(1000, 2.0)]})
    with pytest.raises(SystemExit) as err:
        plot.main([str(tmp_path), "--out", str(tmp_path / "fig")])
    msg = str(err.value)
    assert "2 runs of the group (Pendulum-v1, atq) have seed 0" in msg
    assert "first" in msg and "again" in msg and "they differ in: eval.episodes" in msg


def test_label_key_groups_by_that_key_only_and_warns_about_the_rest(plot, tmp_path, capsys):
    make_run(tmp_path, "a", offline("atq", 0, fraction=0.1), {"eval_return": [(100, 1.0)]})
    make_run(tmp_path, "b", offline("atq", 1, fraction=0.1, dataset="other"), {"eval_return": [(100, 3.0)]})
    assert plot.main([str(tmp_path), "--out", str(tmp_path / "fig"), "--label-key", "dataset.fraction"]) == 0
    table = rows((tmp_path / "fig" / "summary.md").read_text())
    assert [(r[1], r[2], r[-1]) for r in table] == [("atq", "2", "dataset.fraction=0.1")]
    assert "also differ in dataset.name" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="--label-key dataset.fractoin is in no run's config.yaml"):
        plot.main([str(tmp_path), "--out", str(tmp_path / "fig"), "--label-key", "dataset.fractoin"])
