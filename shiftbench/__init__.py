"""ShiftBench: Gymnasium environments whose test tasks drift away from the training tasks.

``import shiftbench`` registers every ``ShiftBench/<Family>-<OOS|IS>-v0`` ID; :func:`suite` and :func:`suites`
give the task distributions and splits of the appendix's Table 2.
"""

from shiftbench.distributions import (
    Distribution,
    Exponential,
    MagnitudeLaw,
    TaskDistribution,
    Uniform,
    check_distribution,
)
from shiftbench.meta_episode import MetaEpisode
from shiftbench.registration import register_all
from shiftbench.suites import FAMILIES, Family, Suite, suite, suites

__version__ = "0.1.0"

__all__ = [
    "FAMILIES",
    "Distribution",
    "Exponential",
    "Family",
    "MagnitudeLaw",
    "MetaEpisode",
    "Suite",
    "TaskDistribution",
    "Uniform",
    "check_distribution",
    "suite",
    "suites",
]

register_all()
