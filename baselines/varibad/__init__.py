"""VariBAD (Zintgraf et al., ICLR 2020): a recurrent encoder's posterior over the task, trained as a VAE on the
rewards (and, where tasks change the dynamics, the next states) of whole meta-episodes, and a PPO policy on the
state and that belief. HyperX (:mod:`baselines.hyperx`) adds its exploration bonuses.

Modules: :mod:`~baselines.varibad.config` (the budget table), :mod:`~baselines.varibad.networks` (encoder,
decoders, policy), :mod:`~baselines.varibad.vae` (the ELBO), :mod:`~baselines.varibad.learner` (the learner
and its scoring agent).
"""
