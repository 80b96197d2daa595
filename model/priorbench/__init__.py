"""PriorBench: sensor input, priors, trips and datasets for prior-aware online mapping (docs/priorbench.md).

Import the modules themselves (``model.priorbench.hdex``, ``.sd``, ``.standin``, ``.retrieval``, ``.trips``,
``.lidar``, ``.dataset``); this package imports nothing, so the service can use ``retrieval`` without the rest.
"""
