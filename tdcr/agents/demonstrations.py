"""The demonstrations schema: transitions of a policy or an expert as an offline-RL dataset.

Stored as a Parquet file, one row per transition:

=================  ========================  ==============================================
column             type                      meaning
=================  ========================  ==============================================
episode            int32                     index of the expert trajectory
step               int32                     step within the episode (0 = first action)
observation        list<float32>[90]         observation before the action (env layout)
action             list<float32>[2]          expert action in [-1, 1] (× 8 mm)
reward             float32                   reward received after the action
next_observation   list<float32>[90]         observation after the action
terminated         bool                      always False (the task never terminates)
truncated          bool                      True on the last step of each trajectory
position_mm        list<float64>[3]          tip position after the action (mm)
=================  ========================  ==============================================

Metadata (schema key ``tdcr``): env id, observation layout, the model file, the experts'
config.

Behaviour cloning (:mod:`tdcr.agents.clone`), DAgger (:mod:`tdcr.agents.dagger`) and prior
data in the replay buffer (:mod:`tdcr.agents.replay`) read and write it; it depends on
nothing above file I/O, so every one of them can import it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from tdcr.errors import TdcrError
from tdcr.io import atomic_path

TRANSITION_COLUMNS = (
    "episode",
    "step",
    "observation",
    "action",
    "reward",
    "next_observation",
    "terminated",
    "truncated",
    "position_mm",
)
"""The columns of a transitions file, in order."""


@dataclass
class Demonstrations:
    """Transitions of all replayed expert trajectories (arrays of equal length)."""

    episode: np.ndarray
    step: np.ndarray
    observation: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_observation: np.ndarray
    truncated: np.ndarray
    positions_mm: np.ndarray
    """(N, 3) tip positions after each action (mm), as the env produced them (for checking
    against the optimiser's prediction); the ``position_mm`` column."""

    def to_parquet(self, path: Path, metadata: dict) -> None:
        size, actions = self.observation.shape[1], self.action.shape[1]
        table = pa.table(
            {
                "episode": pa.array(self.episode, pa.int32()),
                "step": pa.array(self.step, pa.int32()),
                "observation": pa.FixedSizeListArray.from_arrays(
                    pa.array(self.observation.ravel(), pa.float32()), size
                ),
                "action": pa.FixedSizeListArray.from_arrays(
                    pa.array(self.action.ravel(), pa.float32()), actions
                ),
                "reward": pa.array(self.reward, pa.float32()),
                "next_observation": pa.FixedSizeListArray.from_arrays(
                    pa.array(self.next_observation.ravel(), pa.float32()), size
                ),
                "terminated": pa.array(np.zeros(len(self.step), dtype=bool)),
                "truncated": pa.array(self.truncated),
                "position_mm": pa.FixedSizeListArray.from_arrays(
                    pa.array(np.asarray(self.positions_mm, dtype=float).ravel(), pa.float64()), 3
                ),
            }
        ).replace_schema_metadata({"tdcr": json.dumps({"format": "tdcr-demonstrations", **metadata})})
        with atomic_path(Path(path)) as temporary:
            pq.write_table(table, temporary)

    @classmethod
    def from_parquet(cls, path: Path) -> Demonstrations:
        """Read a transitions file; one that is unreadable or lacks a column is refused, naming it."""
        try:
            table = pq.read_table(path)
        except FileNotFoundError:
            raise
        except (pa.ArrowInvalid, OSError) as error:
            raise TdcrError(f"{path}: not a readable Parquet transitions file ({error})") from None
        missing = [name for name in TRANSITION_COLUMNS if name not in table.column_names]
        if missing:
            raise TdcrError(
                f"{path}: transitions file misses column(s) {missing} (written by an older tdcr?); "
                "re-run `tdcr clone` (or the sim expert) to rewrite it"
            )

        def matrix(name: str) -> np.ndarray:
            column = table.column(name).combine_chunks()
            return column.values.to_numpy().reshape(len(column), column.type.list_size)

        return cls(
            table.column("episode").to_numpy(),
            table.column("step").to_numpy(),
            matrix("observation"),
            matrix("action"),
            table.column("reward").to_numpy(),
            matrix("next_observation"),
            table.column("truncated").to_numpy(),
            matrix("position_mm"),
        )


class TransitionRecorder:
    """Collects transitions row by row and hands them over as :class:`Demonstrations`."""

    def __init__(self) -> None:
        self.columns: dict[str, list] = {name: [] for name in Demonstrations.__dataclass_fields__}

    def add(
        self,
        episode: int,
        step: int,
        observation,
        action,
        reward: float,
        next_observation,
        info: dict,
        truncated: bool,
    ) -> None:
        for name, value in (
            ("episode", episode),
            ("step", step),
            ("observation", observation),
            ("action", action),
            ("reward", reward),
            ("next_observation", next_observation),
            ("truncated", truncated),
            ("positions_mm", info["position_mm"]),
        ):
            self.columns[name].append(value)

    def demonstrations(self) -> Demonstrations:
        return Demonstrations(**{name: np.array(values) for name, values in self.columns.items()})
