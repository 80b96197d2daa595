"""PriorDrive model wing: geometry, data, UVE, mapper, training and evaluation.

Never imports ``service`` or ``clients``.
"""
