"""DiAMetR (Ajay et al., NeurIPS 2022): distributionally adaptive meta-RL. Built on ``baselines``' RL2."""
