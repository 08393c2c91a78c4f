"""Trials in the local process pool vs on a local Ray instance (same tiny study, same machine).

Four trials (2 arms × 2 seeds, 2 episodes each) on the exactly linear NARX model, so the
numbers show executor overhead rather than learning. On 2 cores both run 2 trials at a
time; with more cores (or a Ray cluster via ``--address``) the study scales with the
number of trials in flight, since trials are independent.

    python benchmarks/study_executors.py [--json] [--seeds 2] [--episodes 2]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from tdcr.clitools import emit
from tdcr.experiments.study import StudyConfig, run_study
from tdcr.policies.setup import RunSpec
from tdcr.sysid.synthetic import linear_narx


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--seeds", type=int, default=2, help="seeds per arm (2 arms)")
    parser.add_argument("--episodes", type=int, default=2, help="training episodes per trial (× 200 steps)")
    args = parser.parse_args()
    results = {}
    with tempfile.TemporaryDirectory() as scratch:
        model = Path(scratch) / "linear.npz"
        linear_narx().save(model)
        spec = RunSpec(backend="model", model_path=str(model), task="local", goal_mm=(35.0, -17.5, -180.0))
        arms = {"random": None, "again": None}
        config = StudyConfig(arms=arms, seeds=args.seeds, episodes=args.episodes, evaluations=2, spec=spec)
        for executor in ("local", "ray"):
            started = time.perf_counter()
            run_study(config, Path(scratch) / executor, executor=executor, workers=2, progress=False)
            results[f"{executor}_seconds_{len(arms) * args.seeds}_trials"] = time.perf_counter() - started
    emit(results, args.json)


if __name__ == "__main__":
    main()
