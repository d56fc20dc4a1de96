"""pmbc.tuning -- CasADi optimisers that pick g, r_c and alpha (imports model only)."""
