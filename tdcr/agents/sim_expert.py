"""The sim expert: SAC trained on the identified model (thesis §3.4.3), plain or robust.

The plain sim expert trains on the one NARX model; the robust one on a randomised model
backend (:class:`tdcr.envs.RandomisedNarxBackend`: an ensemble of NARX models, random action
delay and tendon gain per episode) so that it does not rely on one model's damping. Both are
then run zero-shot on the plant (fig. 4.9): that error is how good the model-based policy is
before a single plant sample was spent on learning.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from tdcr.agents.config import SacConfig
from tdcr.agents.policy_file import PolicyFile
from tdcr.agents.replay import policy_transitions
from tdcr.agents.sac import evaluation_schedule, train_sac
from tdcr.agents.setup import RunSpec, assemble
from tdcr.envs import PlantBackend
from tdcr.envs.evaluation import plot_rollout, rollout, skew_sine_reference, step_reference
from tdcr.io import write_json_atomic
from tdcr.plant import TwinConfig
from tdcr.plant.factory import build_plant
from tdcr.plant.safety import SafePlant
from tdcr.plotting import new_figure, save_figure

PRIOR_EPISODES = 50
"""Episodes of the trained sim expert on the (first) model kept as prior data."""


def train_sim_expert(
    spec: RunSpec, steps: int, n_evaluations: int, folder: Path, seed: int, twin: TwinConfig, title: str
) -> dict:
    """Train SAC on the model backend of ``spec`` (global task), resuming a killed run; then
    roll it out on the model (step and skew-sine references) and zero-shot on the plant, and
    record ``PRIOR_EPISODES`` episodes on the model as prior data (``rollouts.parquet``).
    The metrics go to ``sim_expert.json``."""
    folder = Path(folder)
    assembled = assemble(spec)
    schedule = evaluation_schedule(steps, n_evaluations, early=1.0)
    result = train_sac(
        assembled.env,
        SacConfig(seed=seed),
        steps,
        folder,
        assembled.evaluator,
        schedule,
        checkpoint_every=max(steps // 4, 200),
        resume=(folder / "checkpoint" / "model.zip").exists(),
        progress=True,
        run_metadata={"spec": spec.to_dict(), "role": title},
    )
    policy = PolicyFile(folder / "policy.pt")
    plain_model = assemble(replace(spec, ensemble_paths=(), randomise_delay_steps=0, randomise_gain=0.0))
    goals = np.array(plain_model.description["evaluation_goals_mm"])
    neutral = plain_model.backend.reset(None).position_mm
    rollouts = {}
    for name, reference in (("step", step_reference(goals)), ("skew", skew_sine_reference(goals, neutral))):
        run = rollout(policy, plain_model.backend, reference)
        plot = plot_rollout(run, folder / f"rollout_{name}.png", f"{title} on the model ({name})")
        rollouts[name] = {**run.metrics(), "plot": str(plot)}
    on_plant = rollout(policy, PlantBackend(SafePlant(build_plant(twin))), step_reference(goals))  # fig. 4.9
    rollouts["plant"] = {
        **on_plant.metrics(),
        "plot": str(plot_rollout(on_plant, folder / "rollout_plant.png", f"{title} on the plant (step)")),
    }
    prior = policy_transitions(policy, plain_model.env, PRIOR_EPISODES, seed)
    prior.to_parquet(
        folder / "rollouts.parquet", {"env_id": "tdcr/Reach-v0", "policy": str(folder / "policy.pt")}
    )
    plot_training(
        result.state.evaluations, folder / "training.png", f"{title}: evaluation over training (fig. 4.10)"
    )
    payload = {
        "evaluations": result.state.evaluations,
        "rollouts": rollouts,
        "policy": str(folder / "policy.pt"),
        "prior_data": str(folder / "rollouts.parquet"),
    }
    write_json_atomic(folder / "sim_expert.json", payload)
    return payload


def plot_training(evaluations: list[dict], path: Path, title: str) -> Path:
    """Evaluation error against training steps."""
    figure, ax = new_figure()
    ax.plot([e["step"] for e in evaluations], [e["score_mm"] for e in evaluations], marker="o")
    ax.set(xlabel="steps", ylabel="evaluation error (mm)", title=title, yscale="log")
    ax.grid(alpha=0.3, which="both")
    return save_figure(figure, path)
