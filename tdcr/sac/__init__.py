"""Stage 6, SAC: Soft Actor-Critic (Stable-Baselines3) on the model or the plant, and its warm starts.

The learner (:mod:`~tdcr.sac.learner`), its configs, evaluations and checkpoints (resumable
runs), the fused critic update, prior-data replay, critic pretraining and the residual or
jump-start guide (:mod:`~tdcr.sac.warm_setup`).

May import: plant, sysid, experts, control, envs, policies.
"""
