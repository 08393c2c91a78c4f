"""Stage 8, APG: policies learned by differentiating through the identified model.

Analytic policy gradients through the NARX model's rollouts (:mod:`~tdcr.apg.learner`), their
config and batched rollouts, and the sim expert (APG, then SAC on the model) that the pipeline
takes to the plant zero-shot.

May import: plant, sysid, experts, control, envs, policies, sac, imitation (the stages
are one line; APG uses none of the last today).
"""
