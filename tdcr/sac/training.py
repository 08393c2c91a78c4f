"""The ``tdcr train`` run: SAC on a run spec, with every check a run makes before it writes
anything (a resume with other options, a policy file that does not fit) and its summary."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tdcr.errors import TdcrError
from tdcr.io import json_differences, load_json_object, with_defaults
from tdcr.policies.policy_file import check_policy_file
from tdcr.policies.setup import RunSpec, assemble, run_spec_defaults
from tdcr.sac.config import SacConfig, SacRun, WarmStartConfig
from tdcr.sac.learner import train_sac


def refuse_changed_resume(run_file: Path, defining: dict[str, Any], defaults: dict[str, Any]) -> None:
    """Refuse to resume the run described by ``run_file`` with other run-defining values,
    naming every field that differs (``defining``: top-level keys of ``run_file``). A field
    that ``run_file`` lacks counts as its value in ``defaults`` (:func:`tdcr.io.with_defaults`)."""
    recorded = with_defaults(load_json_object(run_file), defaults)
    now = json.loads(json.dumps(defining))
    differences = [d for key, value in now.items() for d in json_differences(recorded.get(key), value, key)]
    if differences:
        raise TdcrError(
            f"{run_file}: cannot resume with other options: {'; '.join(differences)}; "
            "repeat the run's options, or start a new run in another --out"
        )


@dataclass(frozen=True)
class TrainRun:
    """What defines a ``tdcr train`` run (what a resume must repeat): where it runs and the SAC run."""

    spec: RunSpec
    sac: SacRun

    def defining(self) -> dict[str, Any]:
        """The run-defining values as ``run.json`` records them."""
        return {**self.sac.record(), "spec": self.spec.to_dict()}


def train_run(run: TrainRun, out: Path, resume: bool, checkpoint_every: int = 2000) -> dict[str, Any]:
    """Train (or resume) ``run`` into ``out``; the steps, time and first/last evaluation scores."""
    out = Path(out)
    if resume and (out / "run.json").exists():
        defaults = {
            "sac": SacConfig().to_dict(),
            "warm_start": WarmStartConfig().to_dict(),
            "spec": run_spec_defaults(run.spec.twin_config),
        }
        refuse_changed_resume(out / "run.json", run.defining(), defaults)
    assembled = assemble(run.spec)
    init = run.sac.init_policy
    if init is not None:  # before the run folder is made (train_sac checks the guide)
        check_policy_file(init, assembled.env, list(run.sac.sac.net_arch))
    result = train_sac(
        assembled.env,
        assembled.evaluator,
        run.sac,
        out,
        checkpoint_every=checkpoint_every,
        resume=resume,
        progress=True,
        run_metadata={"spec": run.spec.to_dict(), "task_description": assembled.description},
    )
    evaluations = result.state.evaluations
    return {
        "out": str(out),
        "steps": int(result.model.num_timesteps),
        "wall_seconds": result.state.wall_seconds,
        "initial_score_mm": evaluations[0]["score_mm"] if evaluations else None,
        "final_score_mm": evaluations[-1]["score_mm"] if evaluations else None,
        "policy": str(out / "policy.pt"),
    }
