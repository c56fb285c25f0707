"""HyperX (Zintgraf et al., ICML 2021): VariBAD with two exploration bonuses on the hyper-state (state and
belief), novelty by random network distillation and the VAE's reward error, annealed to zero over training.

Modules: :mod:`~baselines.hyperx.config`, :mod:`~baselines.hyperx.rnd`, :mod:`~baselines.hyperx.learner`.
"""
