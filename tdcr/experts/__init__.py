"""Stage 2, experts: target points on the model and trajectory-optimised expert demonstrations.

May import: plant, sysid.
"""
