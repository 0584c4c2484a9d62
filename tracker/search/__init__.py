"""The per-frame search: the motion prior, the local search, the start and recovery of lost limbs."""
