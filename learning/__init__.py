"""learning: the learned state-to-plan prior pi_LM and its self-play training (PyTorch)."""
