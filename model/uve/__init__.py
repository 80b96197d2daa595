"""Unified Vector Encoder (UVE): encoder, packing, pre-training and HPQuery / BEV integration.

Modules: ``config`` (dataclasses), ``packing`` (variable-size maps -> padded tensors), ``model`` (the encoder,
``build_uve(cfg)``), ``reference`` (dense-mask version for tests / benchmark), ``data`` (patch sources), ``pretrain``
(noise & mask generator, reconstruction, training), ``hpquery`` and ``bev`` (integration), ``cli``.
Kept import-free so that the ``priordrive`` CLI does not load torch until a UVE command runs.
"""
