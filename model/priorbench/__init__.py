"""PriorBench: sensor input, priors, trips and datasets for prior-aware online mapping (issue 6)."""
