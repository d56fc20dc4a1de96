"""pmbc.robustness -- uncertainty, batched Monte-Carlo evaluation and parallel sweeps (imports model only)."""
