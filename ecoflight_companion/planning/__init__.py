"""Path planners: EcoFlight and the paper's baselines (see issue 4)."""
