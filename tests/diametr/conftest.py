"""The smoke RL2 run and the DiAMetR family trained from it, shared by the family's test modules (trained once)."""

import pytest

from baselines.runs import train_run
from diametr.build import train_family


@pytest.fixture(scope="session")
def rl2_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("rl2") / "run"
    train_run("PointNav-OOS", run, seed=0, budget="smoke", progress=False)
    return run


@pytest.fixture(scope="session")
def family_dir(rl2_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("family") / "fam"
    train_family("PointNav-OOS", rl2_run, out, budget="smoke", progress=False)
    return out
