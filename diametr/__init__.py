"""DiAMetR (Ajay et al., NeurIPS 2022): distributionally adaptive meta-RL. Built on ``baselines``' RL2.

Importing this package is cheap (no torch): the names the command line chooses from live here.
"""

#: Out of support, the task model a family learns (appendix A): the structured reward VAE (eq. 11), its vanilla
#: ablation (Fig. 8), the structured dynamics VAE (eq. 12); :mod:`diametr.task_fit` builds them.
TASK_MODELS = ("structured", "vanilla", "dynamics")
#: Out of support, what a member's imagined latents are drawn relative to (:class:`diametr.task_models.LatentPrior`):
#: eq. 10's ``N(0, I)``, or the task model's aggregate posterior over the train trajectories.
IMAGINED_PRIORS = ("prior", "aggregate")
#: The test-time rules (:mod:`diametr.selection`), each also the name of its records' method (``diametr-<rule>``):
#: DiAMetR (Adapt), Thompson sampling over the members (appendix C); CEM (appendix J); a uniform choice; and the
#: fixed members of Fig. 9, Mid and Conservative.
SELECTORS = ("adapt", "cem", "uniform", "mid", "conservative")
