"""The toy experiment of the ATQ paper (Sec. 5.1, Fig. 1), through the library's estimators.

The "soft Q-function" is known, ``Q~(a) = -||a - 1||^2 + 50``, the policy is ``a = phi + sigma X``
with ``X ~ N(0, I_2)`` and ``sigma = 5``, and policy iteration is gradient ascent on
``J(phi) = E_X[Q~(phi + sigma X)]``, whose maximiser is ``phi = (1, 1)``. Every estimator is a
weighted sum ``G = sum_i w_i grad_phi Q~(phi + sigma x_i)``: the points and weights come from
:class:`torchrl_atq.sampler.SobolNormalSampler`, the actions from
:func:`torchrl_atq.loss.reparameterize_at`, the gradient from autograd. The exact gradient is
``-2 (phi - 1)``, so each estimate's error is known exactly.

Outputs (under ``out_dir``): ``toy_paths.png`` (the ascent paths over the contour map of Q~),
``toy_rmse.png`` (the RMSE of the gradient estimates over the iterations), ``toy_summary.csv`` and
``toy_rmse.csv``; and a printed table: points per iteration (drawn and evaluated, measured and
expected), RMSE per estimator, distance to the optimum at the end.

Run::

    python sota_scripts/toy.py                       # defaults of conf/toy.yaml, a few seconds
    python sota_scripts/toy.py steps=200 lr=0.02 seeds=[0,1,2,3,4,5,6,7] out_dir=/tmp/toy
"""

import hydra
from omegaconf import DictConfig

from torchrl_atq.analysis.toy import run


@hydra.main(version_base="1.3", config_path="../conf", config_name="toy")
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
