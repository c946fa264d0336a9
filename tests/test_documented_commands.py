"""Every recipe command written in README.md and docs/ (docs/*.md, docs/results/*.md) resolves: its
config composes from the recipe's conf dir with its overrides, interpolates, and passes the recipe's
own checks, without training. A command that names a preset, a group option or a key that does not
exist (or a value the recipe refuses) fails here.

The commands are the lines of the ```bash blocks that call ``sota_scripts/atq_sac_online.py`` or
``atq_sac_offline.py`` (``\\`` continuations joined; shell variables set in the same block, ``NAME="..."``
or ``for NAME in a b ...`` (its first value), expanded; what follows ``;``, ``&&``, ``|``, ``>``, ``&`` or
`` #`` cut). A multirun command (``-m``) is expanded as Hydra's basic sweeper does, its preset's
``hydra.sweeper.params`` first and the command line's overrides after them, and every value of every
swept key is resolved at least once, not the whole product: job j is composed with the j-th option of
each swept group (cycling the shorter sweeps), and the other values of a swept key such as ``seed`` are
applied to the first job's composed config as Hydra applies value overrides.
The placeholders of :data:`PLACEHOLDERS` are given a value; a command holding one of :data:`SKIPPED`
is not a command of its own and is listed, not composed.
"""

from __future__ import annotations

import copy
import re
import shlex
from dataclasses import dataclass
from pathlib import Path

import pytest
from conf_dirs import RECIPE_CONF, ROOT, conf_dir
from hydra import compose, initialize_config_dir
from hydra._internal.config_loader_impl import ConfigLoaderImpl
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import MissingConfigException
from hydra.types import RunMode
from omegaconf import OmegaConf, open_dict

from torchrl_atq.recipes.config import check_online_config
from torchrl_atq.recipes.offline import check_offline_config

DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "docs" / "results").glob("*.md"))]
SCRIPT = re.compile(r"(?:^|[\s/])atq_sac_(online|offline)\.py(?=\s|$)")
FENCE = re.compile(r"^\s*```\s*(\w*)\s*$")
SHELLS = {"bash", "sh", "shell", "console"}
#: the placeholders the docs write in a command, and the value each one is composed with
PLACEHOLDERS = {
    "<gpu partition>": "gpu",
    "<cpu partition>": "cpu",
    "<time>": "20260101-000000",
    "<runs>": "runs",
    "$k": "0",  # docs/results/online_quickstart.md: "per run ... seed=$k", the seed of each table row
}
#: a command holding one of these stands for another command (its overrides are not written out)
SKIPPED = {"<same overrides>": "docs/offline.md: the relaunch of a killed run, 'the same command in its run dir'"}
CHECKS = {"online": check_online_config, "offline": check_offline_config}
#: what ends a command on its line: a comment, a command separator, a pipe, a redirection, a background job
END = re.compile(r"\s#|;|&&|\|\||\||\s\d?>|\s&(?:\s|$)")
VARIABLE = re.compile(r"\$\{(\w+)\}|\$(\w+)")


@dataclass(frozen=True)
class Command:
    where: str  # file:line of the block
    recipe: str  # online | offline
    overrides: tuple[str, ...]
    multirun: bool
    text: str  # the command as written, placeholders and variables expanded


def _blocks(path: Path):
    """The shell code blocks of a markdown file: (first line number, text with continuations joined)."""
    lang, start, lines = None, 0, []
    for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        fence = FENCE.match(line)
        if fence and lang is None:
            lang, start, lines = fence.group(1), i, []
        elif fence and not fence.group(1):
            if lang in SHELLS:
                yield start, re.sub(r"\\\s*\n", " ", "\n".join(lines))
            lang = None
        elif lang is not None:
            lines.append(line)


def _expand(line: str, variables: dict[str, str], where: str) -> str:
    for name, value in PLACEHOLDERS.items():
        line = line.replace(name, value)

    def value_of(m):
        name = m.group(1) or m.group(2)
        if name not in variables:
            raise AssertionError(f"{where}: ${name} is not set in its block (set it, or add it to PLACEHOLDERS)")
        return variables[name]

    return VARIABLE.sub(value_of, line)


def documented_commands() -> tuple[list[Command], list[str]]:
    """The recipe commands of README.md and docs/, and the skipped ones (as written)."""
    commands, skipped = [], []
    for path in DOCS:
        rel = path.relative_to(ROOT)
        for start, block in _blocks(path):
            variables: dict[str, str] = {}
            for line in block.splitlines():
                for name, values in re.findall(r"\bfor (\w+) in ([^;]+);", line):
                    variables[name] = values.split()[0]
                assignment = re.match(r"\s*(?:export\s+)?([A-Za-z_]\w*)=(\S.*)$", line)
                script = SCRIPT.search(line)
                if assignment and not script:
                    words = shlex.split(_expand(assignment.group(2), variables, f"{rel}:{start}"))
                    variables[assignment.group(1)] = " ".join(words)
                if not script:
                    continue
                tail = line[script.end() :]
                if any(marker in tail for marker in SKIPPED):
                    skipped.append(f"{rel}:{start}: {line.strip()}")
                    continue
                tail = END.split(_expand(tail, variables, f"{rel}:{start}"), maxsplit=1)[0]
                words = shlex.split(tail)
                flags = [w for w in words if w.startswith("-")]
                assert set(flags) <= {"-m", "--multirun"}, f"{rel}:{start}: flags {flags} in {line.strip()!r}"
                overrides = tuple(w for w in words if not w.startswith("-"))
                commands.append(
                    Command(
                        f"{rel}:{start}", script.group(1), overrides, bool(flags), f"atq_sac_{script.group(1)}.py{tail}"
                    )
                )
    return commands, skipped


COMMANDS, SKIPPED_COMMANDS = documented_commands()


def _is_composed(recipe: str, key: str) -> bool:
    """Whether a swept key is composed job by job: a config group of the recipe, or a hydra key."""
    name = key.lstrip("+~").split("@")[0]
    return name.startswith("hydra") or (RECIPE_CONF[recipe] / name).is_dir()


def _jobs(recipe: str, cmd: Command) -> list[tuple[tuple[str, ...], tuple[str, ...]]]:
    """The jobs to resolve: (the overrides a job is composed with, the value overrides applied one at a
    time to that composed config, as Hydra applies them after composing). A single run is one job; a
    multirun composes the j-th option of every swept group (cycling the shorter sweeps) in job j, and
    tries every other value of a swept key such as ``seed`` on the first job."""
    if not cmd.multirun:
        return [(cmd.overrides, ())]
    cfg = GlobalHydra.instance().hydra.compose_config(
        recipe, list(cmd.overrides), run_mode=RunMode.MULTIRUN, with_log_configuration=False
    )
    params = [f"{key}={value}" for key, value in (cfg.hydra.sweeper.get("params") or {}).items()]
    sweep: dict[str, list[str]] = {}  # as BasicSweeper.split_arguments: a later override of a key replaces it
    for override in OverridesParser.create().parse_overrides([*params, *cmd.overrides]):
        key = override.get_key_element()
        if override.is_sweep_override():
            assert override.is_discrete_sweep() or override.is_range_sweep(), f"{cmd.where}: {key}: not a sweep"
            sweep[key] = [f"{key}={value}" for value in override.sweep_string_iterator()]
        else:
            sweep[key] = [f"{key}={override.get_value_element_as_str()}"]
    groups = {key for key in sweep if _is_composed(recipe, key)}
    width = max([len(sweep[key]) for key in groups], default=1)
    jobs = []
    for j in range(width):
        composed = tuple(values[j % len(values)] if key in groups else values[0] for key, values in sweep.items())
        others = tuple(o for key, values in sweep.items() if key not in groups for o in values[1:]) if j == 0 else ()
        jobs.append((composed, others))
    return jobs


def _check(recipe: str, cfg) -> None:
    OmegaConf.to_container(cfg, resolve=True)
    CHECKS[recipe](cfg)


_OPTIONS: dict[tuple[str, str], list[str]] = {}


def _options(recipe: str, group: str) -> list[str]:
    if (recipe, group) not in _OPTIONS:
        _OPTIONS[(recipe, group)] = GlobalHydra.instance().hydra.config_loader.get_group_options(group)
    return _OPTIONS[(recipe, group)]


_RESOLVED: set[tuple[str, tuple[str, ...], tuple[str, ...]]] = set()


def _resolve(recipe: str, overrides: tuple[str, ...], others: tuple[str, ...] = ()) -> None:
    """Compose one job, interpolate its config and the launcher's, run the recipe's checks; then the
    same for each value override of ``others`` applied to the composed config."""
    if (recipe, overrides, others) in _RESOLVED:
        return
    cfg = compose(recipe, overrides=list(overrides), return_hydra_config=True)
    for group, option in cfg.hydra.runtime.choices.items():  # an optional default would skip a missing one
        if option is not None and (group == "hydra/launcher" or not group.startswith("hydra/")):
            options = _options(recipe, group)
            assert option in options, f"{group}={option} is not an option of {group} ({', '.join(options)})"
    with open_dict(cfg):  # what a launcher sets for each job of a sweep
        cfg.hydra.job.num, cfg.hydra.job.id = 0, "0"
    hydra_config, previous = HydraConfig.instance(), HydraConfig.instance().cfg
    hydra_config.set_config(cfg)  # what ${hydra:...} reads (fig2's sweep subdir)
    try:
        for node in ("run", "sweep", "launcher", "sweeper"):
            OmegaConf.to_container(cfg.hydra[node], resolve=True)
    finally:
        hydra_config.cfg = previous
    with open_dict(cfg):
        del cfg["hydra"]
    _check(recipe, cfg)
    for other in others:
        variant = copy.deepcopy(cfg)
        ConfigLoaderImpl._apply_overrides_to_config(OverridesParser.create().parse_overrides([other]), variant)
        try:
            _check(recipe, variant)
        except Exception as err:
            raise AssertionError(f"with {other}: {type(err).__name__}: {err}") from err
    _RESOLVED.add((recipe, overrides, others))


@pytest.mark.parametrize("cmd", COMMANDS, ids=[f"{c.where}:{c.recipe}:{' '.join(c.overrides)[:60]}" for c in COMMANDS])
def test_a_documented_command_resolves(cmd: Command):
    with initialize_config_dir(config_dir=conf_dir(cmd.recipe), version_base="1.3"):
        for job, others in _jobs(cmd.recipe, cmd):
            try:
                _resolve(cmd.recipe, job, others)
            except Exception as err:
                raise AssertionError(
                    f"{cmd.where}: `{cmd.text.strip()}` does not resolve (job {' '.join(job)}):\n"
                    f"{type(err).__name__}: {err}"
                ) from err


def test_the_documented_commands_are_found():
    """The extraction finds the documented runs: the cluster commands, the multiruns, both recipes."""
    texts = [" ".join(c.overrides) for c in COMMANDS]
    assert len(COMMANDS) >= 60, len(COMMANDS)
    assert {c.recipe for c in COMMANDS} == {"online", "offline"}
    assert sum(c.multirun for c in COMMANDS) >= 25
    assert any("experiment=fig2" in t and "hydra/launcher=slurm" in t for t in texts)
    assert any("experiment=data_fraction" in t and "hydra/launcher=slurm" in t for t in texts)
    assert any("collector.total_frames=1000000" in t for t in texts)  # a 1M-frame run written out
    assert len(SKIPPED_COMMANDS) == len(SKIPPED), SKIPPED_COMMANDS  # each skip still names one command


def test_a_sweep_is_covered_value_by_value():
    """fig2's sweeper params (6 envs x 6 arms x 3 seeds) are 6 composed jobs, every env and arm once, the
    other seeds applied to the first; the command line's sweep replaces the preset's for its key."""
    cmd = Command("test", "online", ("experiment=fig2", "arm=ppo,rpo"), True, "")
    with initialize_config_dir(config_dir=conf_dir("online"), version_base="1.3"):
        jobs = _jobs("online", cmd)
    assert len(jobs) == 6, jobs
    assert jobs[0][1] == ("seed=1", "seed=2") and all(not others for _, others in jobs[1:])
    assert all("seed=0" in job for job, _ in jobs)
    assert {o for job, _ in jobs for o in job if o.startswith("arm=")} == {"arm=ppo", "arm=rpo"}
    assert {o for job, _ in jobs for o in job if o.startswith("env=")} == {
        f"env={e}" for e in ("hopper", "halfcheetah", "ant", "walker2d", "humanoidstandup", "humanoid")
    }


@pytest.mark.parametrize("recipe", ["online", "offline"])
def test_an_unknown_preset_is_refused(recipe):
    """``experiment=<a name with no file>`` fails to compose (a default marked optional would let it run
    the base config), and names the recipe's presets."""
    with initialize_config_dir(config_dir=conf_dir(recipe), version_base="1.3"):
        with pytest.raises(MissingConfigException, match="Could not find 'experiment/fig3'") as err:
            compose(recipe, overrides=["experiment=fig3"])
        assert ("fig2" in str(err.value)) == (recipe == "online"), str(err.value)
        assert ("data_fraction" in str(err.value)) == (recipe == "offline"), str(err.value)
        assert compose(recipe).seed == 0  # no experiment: the base config
