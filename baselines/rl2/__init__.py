"""RL2 (Duan et al. 2016) on two backbones: the names the command line and the other packages choose from.

Importing this package is cheap (no torch): the registries live here, their implementations in the modules.
"""

#: The RL2 learners (:mod:`baselines.learner`): off-policy recurrent SAC (the paper's) and RecurrentPPO.
BACKBONES = ("sac", "ppo")
#: The training budgets of every method's table (:mod:`baselines.rl2.config`, :mod:`diametr.config`).
BUDGETS = ("smoke", "default", "paper")
