"""The warm starts beyond the thesis as study arms, next to the thesis's three.

Every arm starts SAC on the plant's local task from what the model stage produced: the
cloned students (one per seed), the demonstrations, the sim experts and their rollouts on
the model. :func:`beyond_arms` names them; ``tdcr study sample-complexity --arms FILE``
runs any other set.

========================== =====================================================================
arm                        what differs from SAC from scratch (``random``)
========================== =====================================================================
student                    actor = student (the thesis's warm start)
sim_expert                 actor = sim expert (thesis)
robust_sim_expert          actor = sim expert trained on a randomised model ensemble
student_low_entropy        student, exploration std 0.1, α from 0.001, no uniform warm-up
rlpd                       + prior data 50/50 (demos, sim-expert rollouts), LayerNorm critics, UTD 4
critic_pretrained          + critics pretrained on prior data (2,000 TD steps), 1,000 critic-only
                           plant steps
prior_regularised          + β = 1 pull of the actor towards the student
prior_regularised_critic   critic_pretrained + prior_regularised
prior_regularised_strong   prior_regularised_critic with β = 10
rlpd_regularised           rlpd + prior_regularised
residual                   agent learns a correction of ±10 % of the range on top of the student
jump_start                 the student acts for the first 150 steps of each episode, shrinking to
                           0 over 6,000 steps; the agent starts random
droq                       from scratch, critics with dropout 0.01 + LayerNorm, UTD 5
crossq                     from scratch, sb3-contrib CrossQ (UTD 1)
mpc_residual               agent learns a correction of ±10 % of the range on top of MPC (the
                           ``mpc`` stage's controller file), pulled towards no correction in
                           every actor update, 1,000 critic-only plant steps
mpc_alone                  mpc_residual whose actor is never updated (critic-only for the whole
                           budget): its deterministic evaluations are MPC's own, on a plant that
                           saw the same exploration, the baseline mpc_residual must beat
========================== =====================================================================

The critic-only phases (critic_pretrained and the arms built on it, mpc_residual) last 1,000
plant steps or half the trial's budget where that is shorter (:func:`critic_only_steps`).
"""

from __future__ import annotations

from dataclasses import replace

from tdcr.experiments.study import Arm
from tdcr.sac.config import WarmStartConfig

LOW_ENTROPY = {"ent_coef": "auto_0.001", "policy_warmup": True}
"""A learned entropy coefficient starting at 0.001 (SB3 starts at 1, which with rewards of
~0.05 per step makes the entropy bonus dominate and drives the mean action to 0) and the
warm-started policy acting from the first step."""
PRIOR_STD = 0.1
"""Exploration std of a warm-started actor (±0.8 mm of tendon before tanh)."""
HIGH_UTD = 4
"""Gradient steps per plant step of the RLPD arms (≈ 16 ms per plant step: inside 25 ms)."""
CRITIC_ONLY_STEPS = 1000
"""Plant steps of critic-only updates that follow critic pretraining or start a residual on
MPC, at most half a trial's budget (:func:`critic_only_steps`)."""
MPC_RESIDUAL_WARM = WarmStartConfig(
    guide="residual",
    residual_scale=0.1,
    initial_action_std=PRIOR_STD,
    critic_only_steps=CRITIC_ONLY_STEPS,
    prior_regularisation=1.0,
    prior_pull="update",
)
"""The residual on MPC that kept MPC's precision over 10 seeds (``mpc_residual_pulled`` in
benchmarks/RESULTS.md: 0.40 mm final on the twin's local task)."""
MPC_RESIDUAL_SAC = {"learner": "fused", "ent_coef": "auto_0.001", "learning_rate": 1e-4, "batch_size": 256}


def critic_only_steps(budget_steps: int) -> int:
    """The critic-only phase of a trial of ``budget_steps`` plant steps: :data:`CRITIC_ONLY_STEPS`,
    or half the budget where that is shorter, so that the actor learns in every arm that says it
    does (the quick profile's 1,000-step trials: 500)."""
    return min(CRITIC_ONLY_STEPS, budget_steps // 2)


def beyond_arms(
    students: list[str],
    prior_data: list[str],
    sim_expert: str,
    robust_sim_expert: str | None,
    mpc_controller: str | None = None,
    budget_steps: int = 2 * CRITIC_ONLY_STEPS,
) -> dict[str, Arm]:
    """The arms of :mod:`tdcr.experiments.beyond` for trials of ``budget_steps`` plant steps
    (``robust_sim_expert`` only if its file is given, ``mpc_residual`` and ``mpc_alone`` if the
    MPC controller file is)."""
    prior = tuple(prior_data)
    init = tuple(students)
    critic_only = critic_only_steps(budget_steps)
    critic = {"prior_data": prior, "critic_pretrain_steps": 2000, "critic_only_steps": critic_only}
    rlpd = {"prior_data": prior, "critic_layer_norm": True}
    regularised = {"prior_regularisation": 1.0}

    def warm(**fields) -> WarmStartConfig:
        return WarmStartConfig(initial_action_std=PRIOR_STD, **fields)

    arms = {
        "random": Arm(),
        "student": Arm(init=init),
        "sim_expert": Arm(init=(sim_expert,)),
        "student_low_entropy": Arm(init=init, warm=warm(), sac=LOW_ENTROPY),
        "rlpd": Arm(init=init, warm=warm(**rlpd), sac={**LOW_ENTROPY, "gradient_steps": HIGH_UTD}),
        "critic_pretrained": Arm(init=init, warm=warm(**critic), sac=LOW_ENTROPY),
        "prior_regularised": Arm(init=init, warm=warm(**regularised), sac=LOW_ENTROPY),
        "prior_regularised_critic": Arm(init=init, warm=warm(**critic, **regularised), sac=LOW_ENTROPY),
        "prior_regularised_strong": Arm(
            init=init, warm=warm(**critic, prior_regularisation=10.0), sac=LOW_ENTROPY
        ),
        "rlpd_regularised": Arm(
            init=init, warm=warm(**rlpd, **regularised), sac={**LOW_ENTROPY, "gradient_steps": HIGH_UTD}
        ),
        "residual": Arm(
            guide=init, warm=warm(guide="residual", residual_scale=0.1), sac={"ent_coef": "auto_0.001"}
        ),
        "jump_start": Arm(
            guide=init, warm=WarmStartConfig(guide="jump_start", jump_start_steps=150, jump_start_until=6000)
        ),
        "droq": Arm(
            warm=WarmStartConfig(critic_dropout=0.01, critic_layer_norm=True), sac={"gradient_steps": 5}
        ),
        "crossq": Arm(sac={"algorithm": "crossq"}),
    }
    if robust_sim_expert:
        arms["robust_sim_expert"] = Arm(init=(robust_sim_expert,))
    if mpc_controller:
        guide, residual = (mpc_controller,), replace(MPC_RESIDUAL_WARM, critic_only_steps=critic_only)
        arms["mpc_residual"] = Arm(guide=guide, warm=residual, sac=MPC_RESIDUAL_SAC)
        # Never past the critic-only phase, the residual's mean stays 0: every evaluation is MPC's.
        alone = replace(residual, critic_only_steps=budget_steps)
        arms["mpc_alone"] = Arm(guide=guide, warm=alone, sac=MPC_RESIDUAL_SAC)
    return arms


SHAPING = {"motion_penalty": 1.0, "action_penalty": 0.1}
"""Reward shaping of the global policy (the thesis's future work): per step, subtract
1.0 × the tip's motion and 0.1 × the change of action (normalised units) from the reward."""


def global_arms(students: list[str], prior_data: list[str]) -> dict[str, Arm]:
    """Global policy on the plant: from scratch, with reward shaping, and the two local arms
    that kept the student's precision (residual on it; pulled towards it)."""
    arms = beyond_arms(students, prior_data, students[0], None)
    return {
        "random": Arm(),
        "shaped": Arm(spec=SHAPING),
        "student_residual": arms["residual"],
        "student_regularised_strong": arms["prior_regularised_strong"],
    }
