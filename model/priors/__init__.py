"""Prior algorithms shared by PriorBench and the service (neither owns them): local-prior ranking
(:mod:`model.priors.retrieval`), clip + resample into a window (:mod:`model.priors.window`) and the one packer
from a frame's prior vectors to the encoder's batch (:mod:`model.priors.packing`)."""
