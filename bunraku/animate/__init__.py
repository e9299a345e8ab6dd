"""Stage 2: the joint multi-layer keypose transformer, its baselines, checkpoints and CLI."""
