"""Stage 5, experiments: the sample-complexity study and the one-command pipeline."""
