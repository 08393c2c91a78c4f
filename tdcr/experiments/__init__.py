"""Stage 9, experiments: the sample-complexity study and the one-command pipeline.

May import: plant, sysid, experts, control, envs, policies, sac, imitation, apg
(:mod:`tdcr.experiments.pipeline` runs the report too).
"""
