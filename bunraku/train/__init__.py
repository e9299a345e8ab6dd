"""Stage 2 training data, loop and evaluation (the paper's protocol)."""
