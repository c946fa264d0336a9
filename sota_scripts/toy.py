"""The toy experiment of the ATQ paper (Sec. 5.1, Fig. 1), through the library's estimators.

The experiment itself (the known soft Q-function, the estimators, the outputs written under
``out_dir``) is :mod:`torchrl_atq.analysis.toy`; this is its Hydra command line (``conf/toy/toy.yaml``).

Run::

    python sota_scripts/toy.py                       # defaults of conf/toy/toy.yaml, a few seconds
    python sota_scripts/toy.py steps=200 lr=0.02 seeds=[0,1,2,3,4,5,6,7] out_dir=runs/toy
"""

import hydra
from omegaconf import DictConfig

from torchrl_atq.analysis.toy import run


@hydra.main(version_base="1.3", config_path="../conf/toy", config_name="toy")
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
