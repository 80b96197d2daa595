"""PriorBench: priors, trips and sensor simulation for a prior-aware mapping benchmark (docs/priorbench.md).

Import the modules themselves (``model.priorbench.hdex``, ``.sd``, ``.standin``, ``.retrieval``, ``.trips``);
this package imports nothing, so the service can use ``retrieval`` without the rest.
"""
