"""The recipes' algorithms, one module each; ``algo=<name>`` (``conf/<recipe>/algo/<name>.yaml``) picks one.

Each module registers an :class:`~torchrl_atq.recipes.algorithms.base.Algorithm` in its recipe's registry
(:data:`ALGORITHMS`: the offline recipe's, :data:`ONLINE_ALGORITHMS`: the online one's): its loss, its
models where they are not SAC's, whether the ATQ actor term applies to it, the outputs the update step
sums, its settings' checks and its label in the study tables. Adding an algorithm is one module here
(imported below) and one conf file; the factories, the config check, the study labels and the policy
loader read the registry.

Examples:
    >>> from torchrl_atq.recipes.algorithms import ALGORITHMS, get_algorithm
    >>> list(ALGORITHMS)
    ['atq', 'sac_n', 'cql', 'iql', 'bc', 'edac', 'awac', 'td3_bc', 'dt']
    >>> get_algorithm("edac").accepts_estimator, get_algorithm("awac").accepts_estimator
    (True, False)
    >>> get_algorithm("cql").label("atq"), get_algorithm("sac_n").label("sac")
    ('cql-atq', 'sac_n')
    >>> list(ONLINE_ALGORITHMS)
    ['sac', 'td3', 'ddpg', 'ppo', 'rpo']
    >>> BASELINE_ALGOS[:3], update_loss_keys("cql")
    (('cql', 'iql', 'bc'), ('loss_actor', 'loss_qvalue', 'loss_cql', 'loss_alpha', 'loss_alpha_prime'))
"""

from torchrl_atq.recipes.algorithms.base import (
    ALGORITHMS,
    ONLINE_ALGORITHMS,
    Algorithm,
    OfflineAlgorithm,
    get_algorithm,
    register,
)

# isort: off
# each module registers itself; this order is the order of algo.name's choices in messages
from torchrl_atq.recipes.algorithms import sac_n  # noqa: F401,E402
from torchrl_atq.recipes.algorithms import cql  # noqa: F401,E402
from torchrl_atq.recipes.algorithms import iql  # noqa: F401,E402
from torchrl_atq.recipes.algorithms import bc  # noqa: F401,E402
from torchrl_atq.recipes.algorithms import edac  # noqa: F401,E402
from torchrl_atq.recipes.algorithms import awac  # noqa: F401,E402
from torchrl_atq.recipes.algorithms import td3_bc  # noqa: F401,E402
from torchrl_atq.recipes.algorithms import dt  # noqa: F401,E402

# the online recipe's, in the same way
from torchrl_atq.recipes.algorithms import sac  # noqa: F401,E402
from torchrl_atq.recipes.algorithms import td3  # noqa: F401,E402
from torchrl_atq.recipes.algorithms import ddpg  # noqa: F401,E402
from torchrl_atq.recipes.algorithms import ppo  # noqa: F401,E402
from torchrl_atq.recipes.algorithms import rpo  # noqa: F401,E402

# isort: on

__all__ = [
    "ALGORITHMS",
    "BASELINE_ALGOS",
    "OFFLINE_ALGOS",
    "ONLINE_ALGORITHMS",
    "SAC_N_ALGOS",
    "Algorithm",
    "OfflineAlgorithm",
    "get_algorithm",
    "register",
    "update_loss_keys",
]

#: the SAC-N family: ATQSACLoss with the estimator group's actor term
SAC_N_ALGOS = ("atq", "sac_n")
#: every algorithm of the offline recipe (the registry's, in its order)
OFFLINE_ALGOS = tuple(ALGORITHMS)
#: the algorithms beside the SAC-N backbone (the study names them by algorithm, not by estimator)
BASELINE_ALGOS = tuple(name for name in OFFLINE_ALGOS if name not in SAC_N_ALGOS)


def update_loss_keys(name: str) -> tuple[str, ...] | None:
    """The outputs the update step sums for the offline algorithm ``name`` (None: every ``loss_*``)."""
    return get_algorithm(name).update_loss_keys
