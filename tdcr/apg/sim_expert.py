"""The sim expert: a policy trained on the identified model (thesis §3.4.3), plain or robust.

The plain sim expert trains on the one NARX model; the robust one on a randomised model
(an ensemble of NARX models, random action delay and tendon gain per episode) so that it
does not rely on one model's damping. Two learners: SAC one env at a time as the thesis did
(:func:`train_sim_expert`), or analytic policy gradients through the model
(:func:`train_apg_sim_expert`, :mod:`tdcr.apg.learner`; the pipeline's, chosen by the
comparison in ``benchmarks/RESULTS.md``). Both are then run zero-shot on the plant (fig. 4.9):
that error is how good the model-based policy is before a single plant sample was spent on
learning.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from tdcr.apg.config import ApgConfig
from tdcr.apg.learner import train_apg
from tdcr.envs.evaluation import (
    STEPS_PER_GOAL,
    Rollout,
)
from tdcr.io import write_json_atomic
from tdcr.plant.factory import PlantConfig
from tdcr.plotting import new_figure, save_figure
from tdcr.policies.policy_file import PolicyFile
from tdcr.policies.protocol import protocol_rollouts
from tdcr.policies.setup import RunSpec, assemble
from tdcr.sac.callbacks import evaluation_schedule
from tdcr.sac.checkpoint import complete_checkpoint
from tdcr.sac.config import SacConfig, SacRun
from tdcr.sac.learner import BEST_POLICY, train_sac
from tdcr.sac.replay import policy_transitions
from tdcr.sysid.narx import NarxModel

PRIOR_EPISODES = 50
"""Episodes of the trained sim expert on the (first) model kept as prior data."""
THESIS_LAG_STEPS = 11
"""The thesis's lag from command to tip (samples, the cross-correlation peak of fig. 3.8):
the lag bound's default where the plant's own was not measured (the pipeline passes the
``analyze`` stage's peak A→x)."""


def train_sim_expert(
    spec: RunSpec,
    steps: int,
    n_evaluations: int,
    folder: Path,
    seed: int,
    twin: PlantConfig,
    title: str,
    lag_steps: int = THESIS_LAG_STEPS,
) -> dict:
    """Train SAC on the model backend of ``spec`` (global task), resuming a killed run. The sim
    expert is the run's best policy by validation return (``best_policy.pt``), as in the thesis
    ("the agent's policy that lead to the highest return on the validation trajectory", §4.4.1):
    it is rolled out on the model (step and skew-sine references, figs. 4.11, 4.12) and
    zero-shot on the plant (fig. 4.9), records ``PRIOR_EPISODES`` episodes on the model as
    prior data (``rollouts.parquet``) and is what later stages start from. The metrics go to
    ``sim_expert.json``, beside the lag bound for a plant of ``lag_steps``."""
    folder = Path(folder)
    assembled = assemble(spec)
    schedule = evaluation_schedule(steps, n_evaluations, early=1.0)
    result = train_sac(
        assembled.env,
        assembled.evaluator,
        SacRun(SacConfig(seed=seed), steps, schedule),
        folder,
        checkpoint_every=max(steps // 4, 200),
        resume=complete_checkpoint(folder) is not None,
        progress=True,
        run_metadata={"spec": spec.to_dict(), "role": title},
    )
    best = folder / BEST_POLICY
    return finish_sim_expert(
        spec,
        folder,
        seed,
        twin,
        title,
        result.state.evaluations,
        {"learner": "sac", "final_policy": str(folder / "policy.pt")},
        best,
        lag_steps,
    )


def train_apg_sim_expert(
    spec: RunSpec,
    config: ApgConfig,
    folder: Path,
    seed: int,
    twin: PlantConfig,
    title: str,
    lag_steps: int = THESIS_LAG_STEPS,
) -> dict:
    """The sim expert by analytic policy gradients through the model(s) of ``spec`` (its
    ensemble, delay and gain randomisation included; global task's points), validated on the
    nominal model's step reference; then the same rollouts and files as :func:`train_sim_expert`.
    Its ``policy.pt`` is already the best policy by validation."""
    folder = Path(folder)
    plain = assemble(nominal_spec(spec))
    members = [NarxModel.load(Path(path)) for path in (spec.model_path, *spec.ensemble_paths)]
    config = replace(
        config,
        seed=seed,
        max_delay_steps=spec.randomise_delay_steps,
        gain_spread=spec.randomise_gain,
        action_delay_steps=spec.action_delay_steps or 0,
    )
    result = train_apg(
        members,
        np.array(plain.description["points_commands_mm"]),
        np.array(plain.description["points_mm"]),
        plain.reward_weights,
        config,
        folder,
        plain.evaluator,
        metadata={"spec": spec.to_dict(), "role": title},
        joint_motion_penalty=spec.joint_motion_penalty,
    )
    learner = {"learner": "apg", "config": config.to_dict(), "seconds": result.seconds}
    return finish_sim_expert(
        spec, folder, seed, twin, title, result.evaluations, learner, result.policy_path, lag_steps
    )


def nominal_spec(spec: RunSpec) -> RunSpec:
    """``spec`` on its first model alone, without randomisation (targets and evaluation)."""
    return replace(spec, ensemble_paths=(), randomise_delay_steps=0, randomise_gain=0.0)


def lag_bound(reference_mm: np.ndarray, lag_steps: int, followed_mm: np.ndarray | None = None) -> dict:
    """The metrics of a tip that follows ``reference_mm`` exactly, ``lag_steps`` late (holding
    the start before): what a policy seeing only the current goal cannot beat on a moving
    reference with a plant of that lag. With ``followed_mm`` (T, goal_width) the tip follows
    that path instead (the reference's reachable part: ``benchmarks/reference_reach.py``)."""
    reference = np.asarray(reference_mm, dtype=float)
    path = reference if followed_mm is None else np.asarray(followed_mm, dtype=float)
    delayed = np.concatenate([np.repeat(path[:1], lag_steps, axis=0), path[: len(path) - lag_steps]])
    zeros = np.zeros(len(reference))
    no_actions = np.zeros((len(reference), 0))  # a tip that follows by itself: no controller
    return Rollout(reference, delayed, no_actions, zeros, STEPS_PER_GOAL).metrics()


def finish_sim_expert(
    spec: RunSpec,
    folder: Path,
    seed: int,
    twin: PlantConfig,
    title: str,
    evaluations: list[dict],
    learner: dict,
    policy_path: Path,
    lag_steps: int = THESIS_LAG_STEPS,
) -> dict:
    """Roll the sim expert ``policy_path`` (the run's best policy by validation, as in the
    thesis: "the agent's policy that lead to the highest return on the validation
    trajectory", §4.4.1) out on the nominal model (step and skew-sine references, figs. 4.11,
    4.12) and zero-shot on the plant (both references, fig. 4.9), beside the lag bound; record
    ``PRIOR_EPISODES`` episodes on the model as prior data (``rollouts.parquet``); plot the
    validation curve (fig. 4.10); write ``sim_expert.json``. Later stages start from it."""
    policy = PolicyFile(policy_path)
    plain_model = assemble(nominal_spec(spec))
    on_model = protocol_rollouts(
        lambda _b: policy, nominal_spec(spec), title, folder, lambda k: f"rollout_{k}"
    )
    plant_spec = RunSpec(
        backend="plant", model_path=spec.model_path, twin_config=twin.to_dict(), task="global"
    )
    on_plant = protocol_rollouts(lambda _b: policy, plant_spec, title, folder, _plant_stem)  # fig. 4.9
    rollouts = {**on_model, "plant": on_plant["step"], "plant_skew": on_plant["skew"]}
    prior = policy_transitions(policy, plain_model.env, PRIOR_EPISODES, seed)
    prior.to_parquet(folder / "rollouts.parquet", {"env_id": "tdcr/Reach-v0", "policy": str(policy_path)})
    plot_training(evaluations, folder / "training.png", f"{title}: evaluation over training (fig. 4.10)")
    payload = {
        "evaluations": evaluations,
        "rollouts": rollouts,
        "lag_bound": {"lag_steps": lag_steps, **lag_bound(_plant_skew_reference(folder), lag_steps)},
        "learner": learner,
        "policy": str(policy_path),
        "best_evaluation": policy.metadata.get("best_evaluation", policy.metadata.get("best")),
        "prior_data": str(folder / "rollouts.parquet"),
    }
    write_json_atomic(folder / "sim_expert.json", payload)
    return payload


def _model_stem(reference: str) -> str:
    return f"rollout_{reference}"


def _plant_stem(reference: str) -> str:
    return "rollout_plant" if reference == "step" else f"rollout_plant_{reference}"


def _plant_skew_reference(folder: Path) -> np.ndarray:
    """The skew-sine reference the zero-shot plant run followed (saved beside its plot)."""
    with np.load(folder / f"{_plant_stem('skew')}.npz") as run:
        return run["reference_mm"]


def plot_training(evaluations: list[dict], path: Path, title: str) -> Path:
    """Evaluation error against training steps."""
    figure, ax = new_figure()
    ax.plot([e["step"] for e in evaluations], [e["score_mm"] for e in evaluations], marker="o")
    ax.set(xlabel="model steps", ylabel="evaluation error (mm)", title=title, yscale="log")
    ax.grid(alpha=0.3, which="both")
    return save_figure(figure, path)
