"""The pipeline's budgets: a :class:`Profile` per run size (``quick``, ``thesis``)."""

from __future__ import annotations

from dataclasses import dataclass, replace

from tdcr.errors import TdcrError

ENDOSCOPE_PATHS = 2 * 3
"""Command→output paths of the robot the profiles' identification lengths are sized for: the
thesis's endoscope, 2 motors × tip x, y, z (a reference for scaling, not a width: every
array's width comes from the plant or the data)."""


def samples_for_paths(endoscope_samples: int, n_commands: int, n_outputs: int) -> int:
    """An identification length sized for the thesis's endoscope, for a robot of ``n_commands``
    motors and ``n_outputs`` tracked coordinates: as many samples per command→output path
    (n_commands × n_outputs of them, :data:`ENDOSCOPE_PATHS` on the endoscope; rounded down).
    Two sections with the joint sensor (4 × 6 = 24 paths) get 4 times as many: the quick
    profile's 6,000 samples become 24,000, where the two-section NARX met the 20 % bound
    (benchmarks/RESULTS.md; 6,000 and 12,000 did not)."""
    if n_commands < 1 or n_outputs < 1:
        raise TdcrError(f"a robot has at least one command and one output, not {n_commands} and {n_outputs}")
    return endoscope_samples * n_commands * n_outputs // ENDOSCOPE_PATHS


@dataclass(frozen=True)
class Profile:
    """Budgets of one pipeline run (the stages read these by name; each stage's fingerprint
    holds the fields it reads)."""

    name: str
    identification_samples: int
    """Samples of the identification run for the thesis's endoscope (2 motors, 3 outputs; 40
    Hz: 36,000 = the thesis's 15 min); another robot gets as many per command→output path
    (:meth:`for_robot`, :func:`samples_for_paths`: two sections with the joint sensor, 4 × 6
    paths, 4 times as many)."""
    validation_samples: int
    """Samples of the separate validation run (thesis: 4,800 = 2 min)."""
    br_epochs: int
    """NARX stage 1 (Bayesian-regularised LM) epoch cap."""
    lm_epochs: int
    """NARX stage 2 (closed-loop LM) epoch cap."""
    expert_iterations: int
    """L-BFGS-B iterations per round of expert trajectory optimisation."""
    clone_epochs: int
    """Behaviour-cloning epoch cap."""
    sim_expert_steps: int
    """Simulated model steps of the sim expert's analytic-policy-gradient learner
    (iterations × 256 episodes × 120 steps)."""
    sim_expert_evaluations: int
    """Validations of the sim expert over its training."""
    seeds: int
    """Seeds per arm of the sample-complexity study and the beyond-the-thesis arms."""
    study_episodes: int
    """Plant episodes (× 200 steps) per trial of the sample-complexity study (thesis: 300)."""
    study_evaluations: int
    """Evaluations per study trial (thesis: 13)."""
    local_episodes: int
    """Plant episodes of the from-scratch local policy (thesis: 500)."""
    global_episodes: int
    """Plant episodes of the from-scratch global policy (thesis: 500)."""
    global_evaluations: int
    """Evaluations of the global policy on the skew-sine reference (thesis: 20)."""
    beyond_episodes: int
    """Plant episodes per trial of the beyond-the-thesis arms."""
    mpc_horizon: int
    """Commands MPC optimises per solve (25 ms each; it must reach well past the twin's
    8-step dead time, :attr:`tdcr.control.MpcConfig.horizon`)."""
    mpc_iterations: int
    """Levenberg–Marquardt iterations per MPC solve at most."""
    sweep_grid: int
    """Points per axis of the plant's steady-state sweep (fig. 3.10) for a two-motor robot;
    each point holds ≥ 3 s, in real time on a bench. A robot of n motors gets
    ⌈sweep_grid^(2/n)⌉ per axis (about as many points)."""
    calibration_samples: int
    """Samples of the identification run (its first ones) the twin is calibrated on
    (``tdcr plant calibrate --samples``)."""
    length_study_lengths: tuple[int, ...]
    """Identification lengths of the pipeline's identification-length study (samples; each
    its own identification of the plant, with the profile's NARX and MPC budgets)."""
    length_study_excitations: tuple[str, ...]
    """Excitations of the identification-length study (square, multisine)."""
    length_study_seeds: int
    """Excitation seeds per length and excitation of the identification-length study."""

    def for_robot(
        self, n_commands: int, n_outputs: int, identification_samples: int | None = None
    ) -> Profile:
        """This profile for a robot of ``n_commands`` motors and ``n_outputs`` tracked
        coordinates: its identification runs (the model's and the ensemble's) as long as
        :func:`samples_for_paths` makes them, or ``identification_samples`` long when given (a
        user's choice of plant samples against model quality: docs/usage.md); the endoscope's
        (2, 3) profile is returned unchanged. Call it on an endoscope-sized profile
        (``PROFILES``) only: a resolved one would be scaled again."""
        if identification_samples is None:
            identification_samples = samples_for_paths(self.identification_samples, n_commands, n_outputs)
        return replace(self, identification_samples=identification_samples)


PROFILES = {
    "quick": Profile(
        name="quick",
        identification_samples=6_000,
        validation_samples=1_200,
        br_epochs=15,
        lm_epochs=5,
        expert_iterations=30,
        clone_epochs=60,
        sim_expert_steps=2_500_000,
        sim_expert_evaluations=6,
        seeds=2,
        study_episodes=15,
        study_evaluations=5,
        local_episodes=20,
        global_episodes=20,
        global_evaluations=4,
        beyond_episodes=5,
        mpc_horizon=20,
        mpc_iterations=3,
        sweep_grid=5,
        calibration_samples=1_200,
        length_study_lengths=(1_000, 2_000, 4_000),
        length_study_excitations=("square",),
        length_study_seeds=1,
    ),
    "thesis": Profile(
        name="thesis",
        identification_samples=36_000,
        validation_samples=4_800,
        br_epochs=60,
        lm_epochs=40,
        expert_iterations=60,
        clone_epochs=300,
        sim_expert_steps=30_000_000,
        sim_expert_evaluations=100,
        seeds=5,
        study_episodes=300,
        study_evaluations=13,
        local_episodes=500,
        global_episodes=500,
        global_evaluations=20,
        beyond_episodes=40,
        mpc_horizon=20,
        mpc_iterations=6,
        sweep_grid=5,
        calibration_samples=6_000,
        length_study_lengths=(500, 1_000, 2_000, 4_000, 6_000, 12_000, 36_000),
        length_study_excitations=("square", "multisine"),
        length_study_seeds=3,
    ),
}
"""``quick`` finishes in minutes and draws every figure; ``thesis`` uses the thesis's numbers
(its sim expert: 976 learner iterations; quick: 81)."""
