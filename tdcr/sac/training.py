"""The ``tdcr train`` run: SAC on a run spec, with every check a run makes before it writes
anything (a resume with other options, a policy file that does not fit) and its summary."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tdcr.errors import TdcrError
from tdcr.io import json_differences, load_json_object
from tdcr.policies.policy_file import check_policy_file
from tdcr.policies.setup import RunSpec, assemble
from tdcr.sac.config import SacConfig, WarmStartConfig
from tdcr.sac.learner import train_sac


def refuse_changed_resume(
    run_file: Path, defining: dict[str, Any], defaults: dict[str, dict[str, Any]] | None = None
) -> None:
    """Refuse to resume the run described by ``run_file`` with other run-defining values,
    naming every field that differs (``defining``: top-level keys of ``run_file``). A field
    that ``run_file`` lacks under a key of ``defaults`` (a config field added after the run
    was started) counts as that default, the behaviour the run had."""
    recorded = load_json_object(run_file)
    for key, values in (defaults or {}).items():
        if isinstance(recorded.get(key), dict):
            recorded[key] = {**json.loads(json.dumps(values)), **recorded[key]}
    now = json.loads(json.dumps(defining))
    differences = [d for key, value in now.items() for d in json_differences(recorded.get(key), value, key)]
    if differences:
        raise TdcrError(
            f"{run_file}: cannot resume with other options: {'; '.join(differences)}; "
            "repeat the run's options, or start a new run in another --out"
        )


@dataclass(frozen=True)
class TrainRun:
    """What defines a training run (what a resume must repeat)."""

    spec: RunSpec
    sac: SacConfig
    warm: WarmStartConfig
    total_steps: int
    schedule: list[int]
    """Environment steps of the deterministic evaluations."""
    init_policy: Path | None = None
    """Policy file whose weights initialise the actor (None: random)."""
    guide: Path | None = None
    """Policy file of the residual base or jump-start guide."""

    def defining(self) -> dict[str, Any]:
        """The run-defining values as ``run.json`` records them."""
        return {
            "sac": self.sac.to_dict(),
            "warm_start": self.warm.to_dict(),
            "total_steps": self.total_steps,
            "schedule": self.schedule,
            "init": str(self.init_policy or "random"),
            "guide": str(self.guide) if self.guide else None,
            "spec": self.spec.to_dict(),
        }


def train_run(run: TrainRun, out: Path, resume: bool, checkpoint_every: int = 2000) -> dict[str, Any]:
    """Train (or resume) ``run`` into ``out``; the steps, time and first/last evaluation scores."""
    out = Path(out)
    if resume and (out / "run.json").exists():
        defaults = {"sac": SacConfig().to_dict(), "warm_start": WarmStartConfig().to_dict()}
        refuse_changed_resume(out / "run.json", run.defining(), defaults)
    assembled = assemble(run.spec)
    observations = int(assembled.env.observation_space.shape[0])
    if run.init_policy is not None:  # before the run folder is made (train_sac checks the guide)
        check_policy_file(run.init_policy, observations, 2, list(run.sac.net_arch))
    result = train_sac(
        assembled.env,
        run.sac,
        run.total_steps,
        out,
        assembled.evaluator,
        run.schedule,
        init_policy=run.init_policy,
        checkpoint_every=checkpoint_every,
        resume=resume,
        progress=True,
        run_metadata={"spec": run.spec.to_dict(), "task_description": assembled.description},
        warm=run.warm,
        guide_policy=run.guide,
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
