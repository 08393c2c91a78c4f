"""Trials: one SAC training run keyed by (arm, seed), run in its own process.

A trial is described by a plain dict (picklable, JSON-able) and writes everything into its
own folder; a folder with ``trial.json`` (written last, atomically) is finished and skipped
on reruns. A trial records what defines it when it starts (``trial_spec.json``: its
description and the SHA-256 of every file it reads), so a rerun with other options or
rewritten inputs never passes an earlier trial's result off as its own. Executors: a
local process pool (default) or Ray (:mod:`tdcr.executors`).
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from tqdm import tqdm

from tdcr.errors import TdcrError, is_finite_number, is_integer, refuse_unknown_keys
from tdcr.executors import check_executor, worker_pool
from tdcr.io import file_digest, json_differences, load_json_object, with_defaults, write_json_atomic
from tdcr.sac.callbacks import valid_evaluations

TRIAL_RESULT = "trial.json"
"""Written last: its presence means the trial, final rollout included, is done. (Not
``result.json``, which training writes before the final rollout.)"""
TRIAL_SPEC = "trial_spec.json"
"""Written when a trial starts: :func:`trial_record` of the trial."""


TRIAL_RESULT_KEYS = (
    "arm",
    "seed",
    "evaluations",
    "steps",
    "wall_seconds",
    "final_rollout",
    "best_rollout",
    "best_evaluation",
    "description",
)
"""The entries of ``trial.json``."""


def read_trial_result(path: Path, trial: dict[str, Any]) -> dict[str, Any]:
    """A finished trial's ``trial.json``, checked before a study summarises it: its arm and seed,
    integer steps, and evaluations with integer steps and finite scores and returns."""
    result = load_json_object(path)
    refuse_unknown_keys(result, TRIAL_RESULT_KEYS, f"{path}: unknown entries")
    evaluations = result.get("evaluations")
    fits = (
        result.get("arm") == trial["arm"]
        and result.get("seed") == trial["seed"]
        and is_integer(result.get("steps"))
        and is_finite_number(result.get("wall_seconds"))
        and valid_evaluations(evaluations)
        and len(evaluations) > 0
    )
    if not fits:
        raise TdcrError(
            f"{path}: not the result of trial {trial['arm']}-seed{trial['seed']} (it needs arm, seed, "
            "integer steps, finite wall_seconds and evaluations with integer steps and finite score_mm "
            "and return); "
            "delete its folder to run the trial again"
        )
    return result


def trial_record(trial: dict[str, Any]) -> dict[str, Any]:
    """What defines a trial's result: its description (without the folder it runs in and how
    often it checkpoints, which a bit-exact resume makes irrelevant) and the content of every
    file it reads (a policy file or model rewritten under the same name by an upstream
    pipeline stage changes the trial)."""
    spec = trial.get("spec", {})
    paths = [
        trial.get("init"),
        trial.get("guide"),
        *trial.get("warm", {}).get("prior_data", ()),
        spec.get("model_path"),
        *spec.get("ensemble_paths", ()),
    ]
    description = {key: value for key, value in trial.items() if key not in ("folder", "checkpoint_every")}
    return json.loads(
        json.dumps({"trial": description, "files": {path: file_digest(path) for path in paths if path}})
    )


def trial_defaults(trial: dict[str, Any]) -> dict[str, Any]:
    """What a trial record's missing fields count as (:func:`tdcr.io.with_defaults`): the
    defaults of SacConfig, WarmStartConfig and RunSpec (the same rule as ``tdcr train --resume``)."""
    from tdcr.policies.setup import run_spec_defaults
    from tdcr.sac.config import SacConfig, WarmStartConfig

    spec = run_spec_defaults(trial.get("spec", {}).get("twin_config", {}))
    return {"trial": {"sac": SacConfig().to_dict(), "warm": WarmStartConfig().to_dict(), "spec": spec}}


def changed_trials(trials: Iterable[dict[str, Any]]) -> dict[Path, list[str]]:
    """``trial_spec.json`` → differences, for every trial whose folder holds a trial started with
    another record (:func:`trial_record`). A folder without ``trial_spec.json`` (nothing
    started there, or a trial of a tdcr before the record) is not compared."""
    changed = {}
    for trial in trials:
        path = Path(trial["folder"]) / TRIAL_SPEC
        if path.exists():
            recorded = load_json_object(path)
            if set(recorded) != {"trial", "files"} or not all(isinstance(v, dict) for v in recorded.values()):
                raise TdcrError(
                    f"{path}: not a trial record (an object of the objects 'trial' and 'files'); "
                    "delete its folder to run the trial again"
                )
            recorded = with_defaults(recorded, trial_defaults(trial))
            differences = json_differences(recorded, trial_record(trial), "trial")
            if differences:
                changed[path] = differences
    return changed


def run_trial(trial: dict[str, Any]) -> dict[str, Any]:
    """Train one arm/seed as described by ``trial`` (see :func:`trial_spec`); returns its result."""
    import numpy as np
    import torch

    from tdcr.envs.evaluation import STEPS_PER_GOAL, plot_rollout, rollout
    from tdcr.policies.policy_file import PolicyFile
    from tdcr.policies.protocol import protocol_reference
    from tdcr.policies.setup import RunSpec, assemble
    from tdcr.sac.callbacks import evaluation_schedule
    from tdcr.sac.checkpoint import complete_checkpoint
    from tdcr.sac.config import SacConfig, SacRun, WarmStartConfig
    from tdcr.sac.learner import BEST_POLICY, train_sac

    torch.set_num_threads(1)
    folder = Path(trial["folder"])
    if (folder / TRIAL_RESULT).exists():
        return read_trial_result(folder / TRIAL_RESULT, trial)
    folder.mkdir(parents=True, exist_ok=True)
    if not (folder / TRIAL_SPEC).exists():
        write_json_atomic(folder / TRIAL_SPEC, trial_record(trial))
    spec = RunSpec(**trial["spec"])
    assembled = assemble(spec)
    sac = SacConfig.from_dict({**trial["sac"], "seed": trial["seed"]})
    schedule = evaluation_schedule(trial["steps"], trial["evaluations"], early=trial["eval_early"])
    resume = complete_checkpoint(folder) is not None
    run = SacRun(
        sac,
        trial["steps"],
        schedule,
        WarmStartConfig.from_dict(trial.get("warm", {})),
        Path(trial["init"]) if trial["init"] else None,
        Path(trial["guide"]) if trial.get("guide") else None,
    )
    result = train_sac(
        assembled.env,
        assembled.evaluator,
        run,
        folder,
        checkpoint_every=trial.get("checkpoint_every", 0),
        resume=resume,
        run_metadata={"arm": trial["arm"], "spec": trial["spec"]},
    )
    goal = assembled.description.get("goal_mm")
    if goal is not None:  # the last rollout, for the thesis's fig. 4.14
        reference = np.tile(goal, (STEPS_PER_GOAL, 1))
    else:  # a global policy follows the skew-sine reference (fig. 4.17)
        reference = protocol_reference(assembled, "skew")
    final = rollout(result.policy, assembled.backend, reference, assembled.reward_weights)
    np.savez(folder / "last_rollout.npz", reference_mm=final.reference_mm, positions_mm=final.positions_mm)
    plot_rollout(final, folder / "final_rollout.png", f"{trial['arm']} (seed {trial['seed']}), last rollout")
    best = {}
    if (folder / BEST_POLICY).exists():  # the best evaluated policy's rollout (fig. 4.16)
        best_policy = PolicyFile(folder / BEST_POLICY)
        run = rollout(best_policy, assembled.backend, reference, assembled.reward_weights)
        np.savez(folder / "best_rollout.npz", reference_mm=run.reference_mm, positions_mm=run.positions_mm)
        step = best_policy.metadata["best_evaluation"]["step"]
        plot_rollout(
            run, folder / "best_rollout.png", f"{trial['arm']} (seed {trial['seed']}), best (step {step})"
        )
        best = {"best_rollout": run.metrics(), "best_evaluation": best_policy.metadata["best_evaluation"]}
    payload = {
        "arm": trial["arm"],
        "seed": trial["seed"],
        "evaluations": result.state.evaluations,
        "steps": int(result.model.num_timesteps),
        "wall_seconds": result.state.wall_seconds,
        "final_rollout": final.metrics(),
        **best,
        "description": assembled.description,
    }
    write_json_atomic(folder / TRIAL_RESULT, payload)
    return payload


def refuse_changed(changed: dict[Path, list[str]]) -> None:
    """Refuse to run trials when :func:`changed_trials` found folders holding a trial started
    with other options or inputs, naming the first and its differences."""
    if changed:
        path, differences = next(iter(changed.items()))
        raise TdcrError(
            f"{path}: records a trial run with other options or inputs ({len(changed)} such trials): "
            f"{'; '.join(differences)}; repeat its options, or choose another --out"
        )


def run_trials(
    trials: Iterable[dict[str, Any]],
    executor: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    replace_changed: bool = False,
) -> list[dict[str, Any]]:
    """Run every unfinished trial; finished ones are read back. Results in input order.

    An ``executor`` other than :data:`tdcr.executors.EXECUTORS` is refused before anything runs, and so is a
    trial folder holding a trial started with other options or inputs (:func:`changed_trials`)
    unless ``replace_changed``, which deletes those folders and runs their trials again (the
    pipeline's choice: a stage reruns because what it reads changed)."""
    check_executor(executor)
    trials = list(trials)
    changed = changed_trials(trials)
    if not replace_changed:
        refuse_changed(changed)
    for path in changed:
        shutil.rmtree(path.parent)
    results: dict[int, dict] = {}
    pending = []
    for index, trial in enumerate(trials):
        done = Path(trial["folder"]) / TRIAL_RESULT
        if done.exists():
            results[index] = read_trial_result(done, trial)
        else:
            pending.append(index)
    bar = tqdm(total=len(trials), initial=len(results), desc="trials", unit="trial", disable=not progress)
    if pending:
        with worker_pool(executor, workers, address) as pool:
            for position, result in pool.unordered(run_trial, [trials[i] for i in pending]):
                results[pending[position]] = result
                bar.update(1)
    bar.close()
    return [results[i] for i in range(len(trials))]
