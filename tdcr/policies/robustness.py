"""Open-loop robustness of model-based trajectories on the plant (thesis figs. 4.6, 4.7).

A trajectory's inputs are replayed open loop (no feedback) several times on the plant,
each time from a tension reset followed by settling at the start point; the spread of
the final positions shows how repeatable the plant is under those inputs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tdcr.envs import LocalTask, NarxBackend, ReachEnv
from tdcr.experts.trajectories import ExpertSet, goal_points
from tdcr.io import write_json_atomic
from tdcr.plant import Plant
from tdcr.plant.factory import PlantConfig, build_plant
from tdcr.plant.safety import safe_plant
from tdcr.plotting import new_figure, save_figure
from tdcr.policies.policy_file import PolicyFile, check_controller
from tdcr.sysid.narx import NarxModel


@dataclass
class OpenLoopRuns:
    """Tracked paths (repeats, T, n_outputs; the tip's coordinates first) of the replays."""

    paths_mm: np.ndarray

    def metrics(self) -> dict:
        final = self.paths_mm[:, -1]
        centre = final.mean(axis=0)
        return {
            "final_mean_mm": centre.tolist(),
            "final_spread_mm": float(np.linalg.norm(final - centre, axis=1).max()),
            "final_std_mm": final.std(axis=0).tolist(),
        }


def open_loop_spread(
    plant: Plant, inputs_mm: np.ndarray, start_command_mm: np.ndarray, repeats: int, settle_s: float = 2.0
) -> OpenLoopRuns:
    """Replay ``inputs_mm`` open loop ``repeats`` times on ``plant`` (through the safety
    layer); tracked positions (invalid: last valid).

    A safe stop during a replay raises :class:`~tdcr.plant.safety.SafeStopError` (the rest
    of that path would start from a reset, not follow the inputs)."""
    plant = safe_plant(plant)
    paths = []
    for repeat in range(repeats):
        plant.reset()
        stops = plant.stops
        reading = plant.hold(start_command_mm, settle_s)
        last = reading.position_mm
        path = []
        for command in inputs_mm:
            reading = plant.step(command)
            last = reading.position_mm if reading.valid else last
            path.append(last)
        plant.refuse_stops_since(stops, f"open-loop replay {repeat + 1} of {repeats}")
        paths.append(path)
    return OpenLoopRuns(np.array(paths, dtype=float))


def expert_env(model, experts, start: int, goal: int) -> ReachEnv:
    """The model env of a trajectory from expert point ``start`` to ``goal`` (its tip)."""
    task = LocalTask(goal_points(experts, model)[goal], start_command=experts.points_commands_mm[start])
    return ReachEnv(NarxBackend(model), task)


def sim_expert_inputs(
    policy_path: Path, model, experts, start: int, goal: int, steps: int = 40
) -> np.ndarray:
    """The commands (mm) the sim expert gives on the model going from point ``start`` to ``goal``."""
    policy = PolicyFile(policy_path)
    env = expert_env(model, experts, start, goal)
    backend = env.backend
    check_controller(policy, env, str(policy_path))
    observation, _ = env.reset(seed=0)
    commands = []
    for _ in range(steps):
        action = policy(observation)
        commands.append(action * backend.tendon_limit_mm)
        observation, *_ = env.step(action)
    return np.array(commands)


def plot_open_loop(
    result: OpenLoopRuns, goal_mm: np.ndarray, path: Path, title: str, names: tuple[str, ...]
) -> Path:
    """The replays' paths in the first goal coordinate against the last (``names``: the goal's;
    the endoscope's x–z) and the goal."""
    h, v = 0, len(names) - 1
    figure, ax = new_figure()
    for k, run in enumerate(result.paths_mm):
        ax.plot(run[:, h], run[:, v], lw=0.9, label=f"replay {k + 1}")
        ax.scatter(run[-1, h], run[-1, v], s=12)
    ax.scatter(goal_mm[h], goal_mm[v], marker="x", color="k", s=60, label="goal (model)")
    spread = result.metrics()["final_spread_mm"]
    ax.set(
        xlabel=f"tip {names[h]} (mm)",
        ylabel=f"tip {names[v]} (mm)",
        title=f"{title}: open loop on the plant, spread {spread:.1f} mm",
    )
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return save_figure(figure, path)


def robustness_study(model, experts, policy_path: Path, plant: Plant, folder: Path, repeats: int = 5) -> dict:
    """Figs. 4.6 and 4.7: from the centre point to the farthest one, the first expert
    trajectory and the sim expert's own commands on the model, each replayed ``repeats``×
    open loop on ``plant`` (through the safety layer, whose config goes in the JSON); plots
    and ``robustness.json`` in ``folder``."""
    plant = safe_plant(plant)
    names = model.channels.output_names[: model.channels.goal_width]
    tips = goal_points(experts, model)
    centre = len(tips) // 2
    goal = int(np.argmax(np.linalg.norm(tips - tips[centre], axis=1)))
    index = int(np.nonzero((experts.start == centre) & (experts.goal == goal) & (experts.round == 0))[0][0])
    runs = {
        "expert": experts.inputs_mm[index],
        "sim_expert": sim_expert_inputs(policy_path, model, experts, centre, goal),
    }
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    payload = {}
    for name, inputs in runs.items():
        result = open_loop_spread(plant, inputs, experts.points_commands_mm[centre], repeats)
        plot = plot_open_loop(
            result, tips[goal], folder / f"{name}_open_loop.png", name.replace("_", " "), names
        )
        payload[name] = {**result.metrics(), "goal_mm": tips[goal].tolist(), "plot": str(plot)}
    payload["safety"] = plant.description()
    write_json_atomic(folder / "robustness.json", payload)
    return payload


def run_robustness(
    model_path: Path,
    experts_path: Path,
    policy_path: Path,
    plant_config: PlantConfig,
    folder: Path,
    repeats: int = 5,
) -> dict:
    """``tdcr robustness``: :func:`robustness_study` from files, a bad policy file refused
    before the plant is built or anything is written."""
    model, experts = NarxModel.load(model_path), ExpertSet.load(experts_path)
    check_controller(PolicyFile(policy_path), expert_env(model, experts, 0, 0), str(policy_path))
    return robustness_study(model, experts, policy_path, build_plant(plant_config), folder, repeats)
