"""Manufacturing tolerances on the multibody model: linear study, corners, synthesis, Monte Carlo."""
