"""What a recipe run tells its user: the run dir first, one line when a preset is sized for a GPU and
the run is on a CPU, an estimate of its time once its first updates are timed, and a refusal's message
without a traceback, with an exit status of its own (``HYDRA_FULL_ERROR=1`` shows the traceback).

The rules are tested directly (a simulated clock for the estimate, the composed presets for the GPU
rule, every refusal type through ``exit_on_fault``); real runs of both scripts check what a user sees.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conf_dirs import conf_dir
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import OmegaConf, open_dict

from torchrl_atq.recipes.config import ConfigError
from torchrl_atq.recipes.data.transitions import DatasetError, DatasetNotFoundError
from torchrl_atq.recipes.run.checkpoint import CheckpointError
from torchrl_atq.recipes.run.finite import NonFiniteError
from torchrl_atq.recipes.run.logging import (
    ESTIMATE_AFTER_UPDATES,
    RunEstimate,
    evaluations_left,
    format_duration,
)
from torchrl_atq.recipes.run.relaunch import RunDirError
from torchrl_atq.recipes.run.resources import EXIT_STATUSES, ResourceError
from torchrl_atq.recipes.run.run_context import (
    GPU_SIZED,
    TRACEBACK_ENV,
    exit_on_fault,
    gpu_sized_line,
    gpu_sized_settings,
)
from torchrl_atq.recipes.run.run_state import EXIT_INTERRUPTED, EXIT_REFUSED

ROOT = Path(__file__).resolve().parents[1]
ONLINE = ROOT / "sota_scripts" / "atq_sac_online.py"
OFFLINE = ROOT / "sota_scripts" / "atq_sac_offline.py"


def _compose(recipe: str, *overrides: str, hydra_config: bool = False):
    with initialize_config_dir(config_dir=conf_dir(recipe), version_base="1.3"):
        return compose(recipe, overrides=list(overrides), return_hydra_config=hydra_config)


def _env(**extra: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", TRACEBACK_ENV)}
    env.update(PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1", **extra)
    return env


def _run(script: Path, *overrides: str, cwd: Path, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(script), *overrides],
        capture_output=True,
        text=True,
        env=_env(**env),
        cwd=cwd,
        timeout=300,
    )


# ------------------------------------------------------------------------------------ the estimate
class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_the_estimate_is_the_steps_left_times_the_timed_cost_plus_the_evaluations():
    """An online-like loop on a simulated clock: random-action batches (cheap, no updates), then batches
    of updates; evaluations and checkpoints take their own time. The estimate comes at the first batch
    end after ESTIMATE_AFTER_UPDATES updates past the first batch of updates, and its cost per frame is
    the update batches' alone (neither the random phase nor the excluded time)."""
    total, fpb, utd, init_random = 20_000, 100, 1, 500
    random_cost, batch_cost, eval_cost, ckpt_cost = 0.05, 2.0, 7.0, 3.0  # seconds
    eval_interval, ckpt_interval = 1000, 1500
    clock = Clock()
    eta = RunEstimate(
        total, "frames", work="collection and updates", eval_interval=eval_interval, updates=0, clock=clock
    )
    frames = updates = last_eval = last_ckpt = 0
    lines = []
    while frames < total:
        frames += fpb
        if frames >= init_random:
            clock.now += batch_cost
            updates += fpb * utd
        else:
            clock.now += random_cost
        line = eta.mark(frames, updates, last_eval=last_eval)
        if line is not None:
            lines.append((frames, last_eval, line))
        if frames - last_eval >= eval_interval:
            with eta.excluded("evaluation"):
                clock.now += eval_cost
            last_eval = frames
        if frames - last_ckpt >= ckpt_interval:
            with eta.excluded():
                clock.now += ckpt_cost
            last_ckpt = frames
    assert len(lines) == 1  # said once
    at, last_eval_then, line = lines[0]
    first_update_batch = math.ceil(init_random / fpb) * fpb
    assert at == first_update_batch + math.ceil(ESTIMATE_AFTER_UPDATES / (fpb * utd)) * fpb
    per_frame = batch_cost / fpb
    n_evals = evaluations_left(total, last_eval_then, eval_interval)
    expected = (total - at) * per_frame + n_evals * eval_cost
    assert line.startswith(f"Estimate: {format_duration(expected)} more. {total - at:,} frames left at ")
    assert f"at {1000 * per_frame:.1f} ms a frame (collection and updates, timed over 1,000 updates)" in line
    assert f"{n_evals} evaluations at {eval_cost:.2f} s; checkpoints not counted." in line


def test_the_estimate_times_only_this_sessions_updates_and_says_what_it_leaves_out():
    clock = Clock()
    eta = RunEstimate(5000, "updates", work="updates", eval_interval=0, updates=3000, after=100, clock=clock)
    assert eta.mark(3000, 3000, last_eval=2500) is None  # a resumed run's updates are not timed
    for step in range(3001, 3101):
        clock.now += 0.5
        assert eta.mark(step, step, last_eval=2500) is None  # the clock starts after the first update
    clock.now += 0.5
    line = eta.mark(3101, 3101, last_eval=2500)
    assert line == (
        f"Estimate: {format_duration(1899 * 0.5)} more. 1,899 updates left at 500.0 ms an update "
        "(updates, timed over 100 updates); the 1 evaluation and the checkpoints not counted."
    )
    ending = RunEstimate(100, "updates", work="updates", eval_interval=0, updates=0, after=99, clock=clock)
    assert [ending.mark(s, s, last_eval=0) for s in range(1, 101)] == [None] * 100  # timed at the end: no line
    assert ending.done
    assert ESTIMATE_AFTER_UPDATES == 1000


def test_evaluations_left_counts_what_each_recipe_loop_does():
    def online(total, batch, last, interval):  # eval at a batch end once due, and the final one
        n = 0
        for step in range(last + batch, total + batch, batch):
            if interval and step - last >= interval:
                n, last = n + 1, step
        return n + (last != total)

    def offline(total, last, interval):  # eval once due before the end, the final one always
        n = 0
        for step in range(last + 1, total):
            if interval and step - last >= interval:
                n, last = n + 1, step
        return n + 1

    for total in (1000, 1200, 12_000):
        for last in (0, 100, 1000):
            for interval in (0, 100, 300, 1000, 5000):
                if last >= total:
                    continue
                got = evaluations_left(total, last, interval)
                assert got == offline(total, last, interval), (total, last, interval)
                if interval % 100 == 0:
                    assert got == online(total, 100, last, interval), (total, last, interval)


def test_durations_read_in_the_unit_that_fits():
    assert format_duration(59) == "59 s" and format_duration(99.4) == "99 s"
    assert format_duration(100) == f"{100 / 60:.1f} min" and format_duration(90 * 60) == "90.0 min"
    assert format_duration(2 * 3600) == "2.0 h" and format_duration(47 * 3600) == "47.0 h"
    assert format_duration(3 * 86400) == "3.0 days"


# ------------------------------------------------------------------------------------ the GPU rule
@pytest.mark.parametrize(
    ("recipe", "overrides", "gpu_keys"),
    [
        ("online", (), ("collector.total_frames", "estimator.max_level")),  # the paper's HalfCheetah run
        ("online", ("experiment=fig2",), ("collector.total_frames", "estimator.max_level")),
        ("online", ("env=hopper", "estimator=sac"), ("collector.total_frames",)),  # SAC draws no points
        ("online", ("experiment=quickstart",), ()),
        ("online", ("experiment=cpu_study_halfcheetah",), ()),
        ("online", ("experiment=cpu_study_hopper",), ()),
        ("online", ("experiment=cpu_study_crossq",), ()),
        ("offline", (), ("optim.num_updates",)),  # CORL's 3M updates; M=8 there
        ("offline", ("algo=cql",), ("optim.num_updates",)),
        ("offline", ("experiment=cpu_offline_study",), ()),
    ],
)
def test_gpu_sized_presets_are_named_with_the_settings_to_lower(recipe, overrides, gpu_keys):
    cfg = _compose(recipe, *overrides)
    found = gpu_sized_settings(cfg)
    assert list(found) == list(gpu_keys)
    assert found == {key: OmegaConf.select(cfg, key) for key in gpu_keys}
    for key, value in found.items():
        assert value >= GPU_SIZED[key][0]
    line = gpu_sized_line(cfg)
    if not gpu_keys:
        assert line is None
        return
    assert "\n" not in line and line.startswith("On a CPU: ")
    for key in gpu_keys:
        assert f"{key}={found[key]}" in line and f"{key}={GPU_SIZED[key][1]}" in line
    with open_dict(cfg):  # the suggested values are below the rule
        for key in gpu_keys:
            OmegaConf.update(cfg, key, GPU_SIZED[key][1], merge=False)
    assert gpu_sized_settings(cfg) == {}


def test_the_paper_sizes_are_the_rules_thresholds():
    online, offline = _compose("online"), _compose("offline")
    assert online.collector.total_frames == GPU_SIZED["collector.total_frames"][0]  # 1M frames (Table 2)
    assert online.estimator.max_level == 10 >= GPU_SIZED["estimator.max_level"][0]  # M=10 (Table 2)
    assert offline.optim.num_updates >= GPU_SIZED["optim.num_updates"][0]  # CORL's 3M
    quick = _compose("online", "experiment=quickstart")
    assert quick.estimator.max_level < GPU_SIZED["estimator.max_level"][0]


# ------------------------------------------------------------------------------------ refusals
REFUSED = [
    ConfigError("Invalid configuration:\n  - optim.gamma must be a finite number > 0 and <= 1, got 1.5."),
    DatasetError("data/x.hdf5: field 'rewards' has 3 rows, observations 4 (length mismatch)."),
    DatasetNotFoundError("Offline dataset file not found: data/x.hdf5"),
    CheckpointError("Checkpoint path 'runs/x' does not exist."),
    RunDirError("'runs/x' is in use: pid 1 on host is running a run there."),
    ResourceError("replay_buffer.size=10 transitions x 8 bytes needs ... Lower replay_buffer.size."),
]


@pytest.mark.parametrize("err", REFUSED, ids=lambda e: type(e).__name__)
def test_a_refusal_exits_2_with_its_message_and_no_traceback(err, capsys, monkeypatch):
    monkeypatch.delenv(TRACEBACK_ENV, raising=False)
    with pytest.raises(SystemExit) as stop:
        with exit_on_fault():
            raise err
    assert stop.value.code == EXIT_REFUSED and stop.value.__cause__ is None
    assert capsys.readouterr().err == f"Refused: {err}\n(exit status 2; {TRACEBACK_ENV}=1 shows the traceback)\n"
    monkeypatch.setenv(TRACEBACK_ENV, "1")
    with pytest.raises(SystemExit) as stop:
        with exit_on_fault():
            raise err
    assert stop.value.code == EXIT_REFUSED
    printed = capsys.readouterr().err
    assert printed.startswith("Traceback (most recent call last):") and printed.endswith(f"Refused: {err}\n")
    assert f"{type(err).__name__}: " in printed


def test_refusals_have_a_status_of_their_own_and_other_errors_pass_through(capsys, monkeypatch):
    assert EXIT_REFUSED not in (0, 1, 65, 74, EXIT_INTERRUPTED) and EXIT_REFUSED in EXIT_STATUSES
    assert "refused" in EXIT_STATUSES[EXIT_REFUSED] and 1 not in EXIT_STATUSES
    for err in (RuntimeError("a bug"), KeyError("k"), ValueError("some other value")):
        with pytest.raises(type(err)):
            with exit_on_fault():
                raise err
    monkeypatch.setenv(TRACEBACK_ENV, "1")  # a fault keeps its own status and message, never a traceback
    with pytest.raises(SystemExit) as stop:
        with exit_on_fault():
            raise NonFiniteError("Update 3 gave a non-finite loss_actor")
    assert stop.value.code == 65
    assert capsys.readouterr().err == "Stopped: Update 3 gave a non-finite loss_actor\n"


def test_in_a_multirun_a_refusal_goes_on_to_hydra_as_before():
    cfg = _compose("online", hydra_config=True)
    with open_dict(cfg):
        cfg.hydra.mode = RunMode.MULTIRUN
    HydraConfig.instance().set_config(cfg)
    try:
        for err in REFUSED:
            with pytest.raises(type(err)):  # Hydra's run_job records the job as failed; the others run
                with exit_on_fault():
                    raise err
    finally:
        HydraConfig.instance().cfg = None


# ------------------------------------------------------------------------------------ real runs
@pytest.mark.slow
def test_the_scripts_refuse_without_a_traceback_and_show_it_on_request(tmp_path):
    online = _run(ONLINE, "experiment=quickstart", "optim.gamma=1.5", f"hydra.run.dir={tmp_path / 'a'}", cwd=tmp_path)
    assert online.returncode == EXIT_REFUSED, online.stderr[-3000:]
    assert "Refused: Invalid configuration:\n  - optim.gamma must be a finite number > 0 and <= 1, got 1.5.\n" in (
        online.stderr
    )
    assert "Traceback" not in online.stderr and f"{TRACEBACK_ENV}=1 shows the traceback" in online.stderr

    missing = tmp_path / "no_such_run"
    shown = _run(ONLINE, f"resume={missing}", f"hydra.run.dir={tmp_path / 'b'}", cwd=tmp_path, **{TRACEBACK_ENV: "1"})
    assert shown.returncode == EXIT_REFUSED, shown.stderr[-3000:]
    assert "Traceback (most recent call last)" in shown.stderr and "CheckpointError" in shown.stderr
    assert f"Refused: Checkpoint path {str(missing)!r} does not exist." in shown.stderr

    data = tmp_path / "nothing.hdf5"
    no_data = _run(
        OFFLINE,
        "dataset=local_halfcheetah_medium",
        f"dataset.path={data}",
        "optim.num_updates=100",
        f"hydra.run.dir={tmp_path / 'd'}",
        cwd=tmp_path,
    )
    assert no_data.returncode == EXIT_REFUSED, no_data.stderr[-3000:]
    assert f"Refused: Offline dataset file not found: {data}" in no_data.stderr and "Traceback" not in no_data.stderr
    assert no_data.stdout.splitlines()[0] == "Run dir: d"  # relative to where it was launched


@pytest.mark.slow
def test_a_refused_job_of_a_sweep_leaves_the_other_jobs_running(tmp_path):
    sweep = tmp_path / "sweep"
    proc = _run(
        ONLINE,
        "-m",
        "experiment=quickstart",
        "optim.gamma=1.5,0.99",  # job 0 refused, job 1 runs
        "collector.total_frames=200",
        "collector.init_random_frames=100",
        "network.num_cells=16",
        "optim.batch_size=16",
        "eval.episodes=1",
        "progress_bar=false",
        "logger.backend=none",
        f"hydra.sweep.dir={sweep}",
        cwd=tmp_path,
    )
    assert proc.returncode != 0  # Hydra reports the failed job once the sweep is done, as before
    assert "optim.gamma must be a finite number > 0 and <= 1, got 1.5." in proc.stderr
    summaries = [json.loads(p.read_text()) for p in sweep.glob("*/summary.json")]
    assert len(summaries) == 1 and summaries[0]["finished"] and summaries[0]["frames"] == 200


def _first_update_and_estimate_step(init_random: int, per_step: int, updates_per_step: int) -> tuple[int, int]:
    """The step of a run's first updates and the step where its estimate comes (the recipes' loop)."""
    first = math.ceil(max(init_random, per_step) / per_step) * per_step
    return first, first + math.ceil(ESTIMATE_AFTER_UPDATES / updates_per_step) * per_step


@pytest.mark.slow
def test_an_online_run_prints_its_run_dir_first_and_its_estimate(tmp_path):
    total, fpb, init_random, interval = 1400, 100, 100, 500
    proc = _run(
        ONLINE,
        "experiment=quickstart",
        "estimator=sac",
        f"collector.total_frames={total}",
        f"collector.init_random_frames={init_random}",
        f"collector.frames_per_batch={fpb}",
        "network.num_cells=32",
        "optim.batch_size=32",
        f"eval.interval_frames={interval}",
        "eval.episodes=2",
        "checkpoint.interval_frames=0",
        "logger.backend=none",
        f"hydra.run.dir={tmp_path / 'run'}",
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.splitlines()
    assert lines[0] == "Run dir: run", lines[:3]
    assert not any(line.startswith("On a CPU") for line in lines)  # a CPU-sized preset
    estimates = [line for line in lines if line.startswith("Estimate: ")]
    assert len(estimates) == 1, proc.stdout[-3000:]
    _, at = _first_update_and_estimate_step(init_random, fpb, fpb)
    last_eval = (at // interval) * interval if at % interval else at - interval  # the estimate precedes the eval
    n_evals = evaluations_left(total, last_eval, interval)
    assert f" {total - at:,} frames left at " in estimates[0], estimates[0]
    assert "(collection and updates, timed over 1,000 updates)" in estimates[0]
    assert f", {n_evals} evaluation{'s' if n_evals > 1 else ''} at " in estimates[0]  # evaluations were timed
    before = lines[: lines.index(estimates[0])]
    assert [int(m) for m in re.findall(r"^\[eval\] frames=(\d+)", "\n".join(before), re.M)] == list(
        range(interval, at + 1, interval)
    )
    done = [line for line in lines if line.startswith("Done: ")]
    assert done and done[0].endswith("Run dir: run")


@pytest.mark.slow
def test_an_offline_run_prints_its_run_dir_first_and_its_estimate(tmp_path):
    spec = importlib.util.spec_from_file_location("make_dataset", ROOT / "sota_scripts" / "make_dataset.py")
    make_dataset = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make_dataset)
    data = tmp_path / "hc-random.hdf5"
    make_dataset.main(["random", "--env", "HalfCheetah-v5", "--steps", "1200", "--out", str(data), "--num-envs", "1"])
    total = 1150
    proc = _run(
        OFFLINE,
        "dataset=local_halfcheetah_medium",
        f"dataset.path={data}",
        "network.num_cells=16",
        "network.depth=2",
        "dataset.num_qvalue_nets=2",
        "dataset.max_level=2",
        "optim.batch_size=16",
        f"optim.num_updates={total}",
        "eval.interval_updates=0",
        "scheduler.feed=dataset",
        "eval.final_episodes=1",
        "eval.max_steps=20",
        "checkpoint.interval_updates=0",
        "logger.backend=none",
        "progress_bar=false",
        f"hydra.run.dir={tmp_path / 'run'}",
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.splitlines()
    assert lines[0] == "Run dir: run", lines[:3]
    assert not any(line.startswith("On a CPU") for line in lines)
    estimates = [line for line in lines if line.startswith("Estimate: ")]
    _, at = _first_update_and_estimate_step(0, 1, 1)
    assert estimates == [estimates[0]] and f" {total - at:,} updates left at " in estimates[0], proc.stdout[-2000:]
    assert "ms an update (updates, timed over 1,000 updates); the 1 evaluation and the checkpoints" in estimates[0]


@pytest.mark.slow
def test_a_gpu_sized_preset_on_a_cpu_says_so_before_it_trains(tmp_path):
    """``experiment=fig2`` (1M frames, M=10) started on the CPU and stopped once its first lines are out."""
    proc = subprocess.Popen(
        [sys.executable, str(ONLINE), "experiment=fig2", "device=cpu", f"hydra.run.dir={tmp_path / 'fig2'}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=_env(),
        cwd=tmp_path,
    )
    lines = []
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and len(lines) < 2:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line.rstrip("\n"))
    finally:
        proc.kill()
        proc.wait()
    assert lines[:1] == ["Run dir: fig2"], lines
    gpu = lines[1]
    assert gpu == gpu_sized_line(_compose("online", "experiment=fig2")), gpu
    assert "collector.total_frames=1000000 and estimator.max_level=10 are sized for a GPU" in gpu
    assert "collector.total_frames=50000 estimator.max_level=5" in gpu


def test_make_dataset_refuses_a_bad_policy_or_argument_with_status_2(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv(TRACEBACK_ENV, raising=False)
    spec = importlib.util.spec_from_file_location("make_dataset", ROOT / "sota_scripts" / "make_dataset.py")
    make_dataset = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make_dataset)
    missing = tmp_path / "no_run"
    for argv, message in (
        (["medium", "--policy", str(missing), "--out", str(tmp_path / "x.hdf5")], f"{str(missing)!r} does not exist"),
        (["train", "--env", "HalfCheetah-v5", "--out", "unused"], "make_dataset.py train was removed"),
    ):
        with pytest.raises(SystemExit) as stop:
            make_dataset.cli(argv)
        assert stop.value.code == EXIT_REFUSED and stop.value.__cause__ is None
        err = capsys.readouterr().err
        assert err.startswith("Refused: ") and message in err and "Traceback" not in err, err
    assert not (tmp_path / "x.hdf5").exists()
