"""The pipeline's runner: stages, their fingerprints, and resuming where a run stopped.

A stage's outputs live in its own sub-folder of ``DIR``; ``DIR/pipeline.json`` records a
fingerprint (hash of the profile values the stage reads and of its upstream fingerprints)
per finished stage. A stage reruns when its fingerprint changes or an output is missing,
so a killed pipeline resumes where it stopped and an unchanged one does nothing. The
stages themselves are :data:`tdcr.experiments.pipeline.STAGES`.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from tdcr.errors import TdcrError, is_finite_number, refuse_unknown_keys
from tdcr.experiments.profiles import Profile
from tdcr.io import load_json_object, write_json_atomic
from tdcr.plant import ConfigError, TwinConfig
from tdcr.plant.factory import PlantConfig


@dataclass
class Stage:
    """One step of the pipeline: what it reads, what it needs done first, what it writes."""

    name: str
    reads: tuple[str, ...]
    """Profile fields the stage depends on."""
    upstream: tuple[str, ...]
    outputs: tuple[str, ...]
    """Files (relative to DIR) that must exist for the stage to count as done."""
    run: Callable[[Context], dict]


@dataclass
class Context:
    """What a stage's function gets: the run's folder, budgets, twin, seed and trial executor."""

    folder: Path
    profile: Profile
    twin: PlantConfig
    seed: int
    executor: str = "local"
    workers: int | None = None

    def path(self, relative: str) -> Path:
        return self.folder / relative


def fingerprint(stage: Stage, profile: Profile, twin: PlantConfig, seed: int, done: dict[str, Any]) -> str:
    payload = {
        "stage": stage.name,
        "profile": {k: getattr(profile, k) for k in stage.reads},
        "twin": twin.to_dict(),
        "seed": seed,
        "upstream": {
            name: [done.get(name, {}).get("fingerprint"), done.get(name, {}).get("finished")]
            for name in stage.upstream
        },
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


STAGE_KEYS = ("fingerprint", "seconds", "finished")
"""What ``pipeline.json`` records of each finished stage."""


def read_pipeline_state(path: Path) -> dict[str, Any]:
    """``pipeline.json``, checked: a profile name and, per finished stage, its fingerprint (a
    string) and finite ``seconds`` and ``finished`` (a damaged record is refused, not rerun over)."""
    state = load_json_object(path)
    refuse_unknown_keys(state, ("profile", "stages"), f"{path}: unknown entries")
    stages = state.get("stages")
    fits = isinstance(state.get("profile"), str) and isinstance(stages, dict)
    for record in stages.values() if fits else ():
        fits = fits and isinstance(record, dict) and set(record) == set(STAGE_KEYS)
        fits = fits and isinstance(record["fingerprint"], str)
        fits = fits and all(is_finite_number(record[k]) for k in ("seconds", "finished"))
    if not fits:
        raise TdcrError(
            f"{path}: not a pipeline record (a profile name and, per stage, {list(STAGE_KEYS)}: a string "
            "and two finite numbers); delete it to run every stage again"
        )
    return state


def workers_for(plant: PlantConfig, executor: str, workers: int | None) -> int | None:
    """How many jobs may drive ``plant`` at once: ``workers`` on a twin (each job builds its
    own); one on a bench, which is one robot (another executor than the local one refused)."""
    if isinstance(plant, TwinConfig):
        return workers
    if executor != "local":
        raise ConfigError(
            f"a bench is one robot: its trials run one after another here, not on {executor!r}; "
            "drop --executor (docs/bench.md)"
        )
    return 1


def run_stages(
    stages: list[Stage],
    folder: Path,
    profile: Profile,
    twin: PlantConfig,
    seed: int = 0,
    executor: str = "local",
    workers: int | None = None,
    log: Callable[[str], None] = print,
) -> dict:
    """Run every one of ``stages`` (in order) that is not already done; returns the state of all
    stages (``stages``), the names of those that ran now (``ran``) and the seconds it took."""
    workers = workers_for(twin, executor, workers)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    state_path = folder / "pipeline.json"
    done = read_pipeline_state(state_path)["stages"] if state_path.exists() else {}
    ctx = Context(folder, profile, twin, seed, executor, workers)
    write_json_atomic(
        folder / "pipeline_config.json", {"profile": asdict(profile), "twin": twin.to_dict(), "seed": seed}
    )
    started, ran = time.perf_counter(), []
    for number, stage in enumerate(stages, start=1):
        key = fingerprint(stage, profile, twin, seed, done)
        complete = all((folder / output).exists() for output in stage.outputs)
        if done.get(stage.name, {}).get("fingerprint") == key and complete:
            log(f"[{number}/{len(stages)}] {stage.name}: up to date, skipped")
            continue
        elapsed = time.perf_counter() - started
        log(f"[{number}/{len(stages)}] {stage.name} ... (pipeline {elapsed:.0f} s so far)")
        stage_started = time.perf_counter()
        stage.run(ctx)
        done[stage.name] = {
            "fingerprint": key,
            "seconds": time.perf_counter() - stage_started,
            "finished": time.time(),
        }
        write_json_atomic(state_path, {"profile": profile.name, "stages": done})
        ran.append(stage.name)
        log(f"[{number}/{len(stages)}] {stage.name} done in {done[stage.name]['seconds']:.0f} s")
    return {
        "folder": str(folder),
        "profile": profile.name,
        "stages": done,
        "ran": ran,
        "seconds": time.perf_counter() - started,
    }
