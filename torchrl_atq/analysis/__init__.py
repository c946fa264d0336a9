"""Analysis of finished runs; ``sota_scripts/plot.py`` and ``sota_scripts/study.py`` are command lines over it.

* :mod:`~torchrl_atq.analysis.runs`: finding and reading run directories, settings vs bookkeeping;
* :mod:`~torchrl_atq.analysis.curves`: learning curves and summary tables of grouped runs (plot.py);
* :mod:`~torchrl_atq.analysis.study`: the evidence study's checks, rliable statistics, records and
  resume commands (study.py);
* :mod:`~torchrl_atq.analysis.power`: the seeds a t-test needs to detect a measured difference.

matplotlib and rliable are imported where they are used (the ``study`` extra), not here.
"""

from torchrl_atq.analysis.power import power_two_sample, seeds_for_power

__all__ = ["power_two_sample", "seeds_for_power"]
