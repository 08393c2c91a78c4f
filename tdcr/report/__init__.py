"""Stage 10, report: one self-contained HTML page and a JSON summary of a pipeline run.

May import: plant, sysid, experts, control, envs, policies, sac, imitation, apg, experiments.
"""
