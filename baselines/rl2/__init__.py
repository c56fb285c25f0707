"""RL2 (Duan et al. 2016) on two backbones: the names the command line and the other packages choose from.

Importing this package is cheap (no torch): the registries live here, their implementations in the modules.
"""

#: The RL2 learners (:mod:`baselines.learner`): off-policy recurrent SAC (the paper's) and RecurrentPPO.
BACKBONES = ("sac", "ppo")
#: The training budgets of every method's table (:mod:`baselines.rl2.config`, :mod:`diametr.config`).
BUDGETS = ("smoke", "default", "paper")


def family_version(suite: str) -> str:
    """``"<family>-v<N>"`` of ``suite`` (``"WindNav-v1"``): the key of a budget table's row for one version."""
    import shiftbench

    s = shiftbench.suite(suite)
    return f"{s.family.name}-v{s.version}"


def budget_row(table: dict, suite: str, budget: str):
    """``suite``'s row of a budget table keyed by ``(family or "<family>-v<N>" or "*", budget)``: the row of its
    version, else of its family, else ``"*"``; a ``ValueError`` names a budget not in :data:`BUDGETS`."""
    import shiftbench

    if budget not in BUDGETS:
        raise ValueError(f"budget must be one of {', '.join(BUDGETS)}, got {budget!r}")
    keys = ((family_version(suite), budget), (shiftbench.suite(suite).family.name, budget), ("*", budget))
    return next(table[key] for key in keys if key in table)
