# Pseudo-label rounds of the self-training (paper Algorithm 1); the stages (HRR, filtering,
# fusion, Poisson, rendering) arrive with issue 5, which task=pseudo and task=self_train will run.
rounds: 2
