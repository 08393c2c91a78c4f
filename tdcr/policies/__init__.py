"""Stage 5, policies: a controller on the evaluation protocol, whatever made it.

The policy file format (an actor network, or an MPC controller file), the run's assembly
(:class:`~tdcr.policies.setup.RunSpec`: backend, task, goals, reference), evaluation and the
open-loop robustness replay, MPC wrapped as a policy and exported as a controller file, and the
transitions a policy leaves on the env (:mod:`~tdcr.policies.demonstrations`, read by SAC's
prior data and by cloning).

May import: plant, sysid, experts, control, envs. Every learner after it reads and writes
its files.
"""
