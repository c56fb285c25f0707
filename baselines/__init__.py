"""Agents to score against: RL2 (recurrent SAC; RecurrentPPO), VariBAD, HyperX, SAC, scripted searcher, oracle.

Importing this package is cheap (no torch): the registries live here and in the subpackages' ``__init__``.
"""

#: The methods a run directory trains (``shiftbench train METHOD``; DiAMetR's families are trained from RL2 runs).
METHODS = ("rl2", "varibad", "hyperx")
