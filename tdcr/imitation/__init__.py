"""Stage 7, imitation: students cloned from demonstrations (thesis §3.4.2).

The experts replayed in the model env, behaviour cloning into a SAC actor (so SAC can start
from it), the students of many seeds, and DAgger on MPC's labels.

May import: plant, sysid, experts, control, envs, policies, sac.
"""
