"""Where each recipe's Hydra configs live: one directory per recipe, the groups both recipes use in
conf/shared/ and linked into each recipe's directory. The tests compose through these constants.

Examples:
    >>> conf_dir("online") == str(ONLINE_CONF)
    True
    >>> (OFFLINE_CONF / "offline.yaml").is_file(), (ONLINE_CONF / "dataset").exists()
    (True, False)
"""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
ONLINE_CONF = CONF / "online"  # sota_scripts/atq_sac_online.py: online.yaml, algo/ arm/ loss/ experiment/
OFFLINE_CONF = CONF / "offline"  # sota_scripts/atq_sac_offline.py: offline.yaml, algo/ dataset/ experiment/
TOY_CONF = CONF / "toy"  # sota_scripts/toy.py: toy.yaml
SHARED_CONF = CONF / "shared"  # env/, estimator/, hydra/launcher/
RECIPE_CONF = {"online": ONLINE_CONF, "offline": OFFLINE_CONF, "toy": TOY_CONF}


def conf_dir(recipe: str) -> str:
    """The config directory of ``recipe`` (its config name: online, offline or toy), as
    ``initialize_config_dir`` takes it."""
    if recipe not in RECIPE_CONF:
        raise ValueError(f"recipe must be one of {', '.join(RECIPE_CONF)}, got {recipe!r}")
    return str(RECIPE_CONF[recipe])
