"""The demonstrations schema: transitions of a policy or an expert as an offline-RL dataset.

Stored as a Parquet file, one row per transition:

=================  ========================  ==============================================
column             type                      meaning
=================  ========================  ==============================================
episode            int32                     index of the expert trajectory
step               int32                     step within the episode (0 = first action)
observation        list<float32>[size]       observation before the action (env layout)
action             list<float32>[n_u]        expert action in [-1, 1] (× 8 mm)
reward             float32                   reward received after the action
next_observation   list<float32>[size]       observation after the action
terminated         bool                      always False (the task never terminates)
truncated          bool                      True on the last step of each trajectory
position_mm        list<float64>[n_y]        tracked positions after the action (mm)
=================  ========================  ==============================================

The widths are the env's (the endoscope's: observation 90, 2 actions, tip x, y, z).

Metadata (schema key ``tdcr``): env id, observation layout, the model file, the experts'
config.

Behaviour cloning (:mod:`tdcr.imitation.clone`), DAgger (:mod:`tdcr.imitation.dagger`) and prior
data in the replay buffer (:mod:`tdcr.sac.replay`) read and write it; it depends on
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
DEMONSTRATIONS_FORMAT = "tdcr-demonstrations"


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
    """(N, n_outputs) tracked positions after each action (mm), as the env produced them (for
    checking against the optimiser's prediction); the ``position_mm`` column."""

    def to_parquet(self, path: Path, metadata: dict) -> None:
        size, actions = self.observation.shape[1], self.action.shape[1]
        positions = np.asarray(self.positions_mm, dtype=float)
        # No transitions have no shape; Arrow's lists need a width: one coordinate then.
        coordinates = positions.shape[1] if positions.ndim == 2 else 1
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
                "truncated": pa.array(self.truncated, pa.bool_()),
                "position_mm": pa.FixedSizeListArray.from_arrays(
                    pa.array(positions.ravel(), pa.float64()), coordinates
                ),
            }
        ).replace_schema_metadata({"tdcr": json.dumps({"format": DEMONSTRATIONS_FORMAT, **metadata})})
        with atomic_path(Path(path)) as temporary:
            pq.write_table(table, temporary)

    @classmethod
    def from_parquet(cls, path: Path) -> Demonstrations:
        """Read a transitions file; one that is unreadable, lacks or adds a column, has a column
        of another type, nulls or non-finite values, actions outside [-1, 1] or metadata that
        does not say it is a transitions file is refused, naming it."""
        try:
            table = pq.read_table(path)
        except FileNotFoundError:
            raise
        except (pa.ArrowInvalid, OSError) as error:
            raise TdcrError(f"{path}: not a readable Parquet transitions file ({error})") from None
        _check_table(path, table)

        def matrix(name: str) -> np.ndarray:
            column = table.column(name).combine_chunks()
            return column.values.to_numpy().reshape(len(column), column.type.list_size)

        demonstrations = cls(
            table.column("episode").to_numpy(),
            table.column("step").to_numpy(),
            matrix("observation"),
            matrix("action"),
            table.column("reward").to_numpy(),
            matrix("next_observation"),
            table.column("truncated").to_numpy(),
            matrix("position_mm"),
        )
        for name in ("observation", "action", "reward", "next_observation", "positions_mm"):
            if not np.all(np.isfinite(getattr(demonstrations, name))):
                raise TdcrError(f"{path}: column {name} is not finite; {REWRITE}")
        if np.any(np.abs(demonstrations.action) > 1):
            raise TdcrError(f"{path}: actions lie outside [-1, 1] (the env's action space); {REWRITE}")
        return demonstrations


REWRITE = "re-run `tdcr clone` (or the sim expert) to rewrite it"
COLUMN_TYPES = {
    "episode": pa.int32(),
    "step": pa.int32(),
    "observation": pa.float32(),
    "action": pa.float32(),
    "reward": pa.float32(),
    "next_observation": pa.float32(),
    "terminated": pa.bool_(),
    "truncated": pa.bool_(),
    "position_mm": pa.float64(),
}
"""Each column's type (of its values, for the fixed-size list columns)."""
LIST_COLUMNS = ("observation", "action", "next_observation", "position_mm")


def _check_table(path: Path, table: pa.Table) -> None:
    """Refuse a table that is not a transitions file as :meth:`Demonstrations.to_parquet` writes it."""
    columns = set(table.column_names)
    missing, unknown = sorted(set(TRANSITION_COLUMNS) - columns), sorted(columns - set(TRANSITION_COLUMNS))
    if missing or unknown:
        found = f"misses column(s) {missing}" if missing else f"has unknown column(s) {unknown}"
        raise TdcrError(f"{path}: transitions file {found} (written by another tdcr?); {REWRITE}")
    try:
        metadata = json.loads((table.schema.metadata or {}).get(b"tdcr", b"{}"))
    except (json.JSONDecodeError, UnicodeDecodeError):
        metadata = None
    if not isinstance(metadata, dict) or metadata.get("format") != DEMONSTRATIONS_FORMAT:
        raise TdcrError(f"{path}: metadata does not say format={DEMONSTRATIONS_FORMAT!r}; {REWRITE}")
    for name, value_type in COLUMN_TYPES.items():
        column_type = table.schema.field(name).type
        if name in LIST_COLUMNS:
            ok = pa.types.is_fixed_size_list(column_type) and column_type.value_type == value_type
        else:
            ok = column_type == value_type
        expected = f"fixed-size list<{value_type}>" if name in LIST_COLUMNS else str(value_type)
        if not ok:
            raise TdcrError(f"{path}: column {name} has type {column_type}, expected {expected}; {REWRITE}")
        column = table.column(name)
        values = column.combine_chunks().flatten() if name in LIST_COLUMNS else column
        if column.null_count or values.null_count:
            raise TdcrError(f"{path}: column {name} has missing values; {REWRITE}")
    sizes = {name: table.schema.field(name).type.list_size for name in ("observation", "next_observation")}
    if sizes["observation"] != sizes["next_observation"]:
        raise TdcrError(f"{path}: observations and next observations differ in size ({sizes}); {REWRITE}")
    if table.schema.field("position_mm").type.list_size < 1:
        raise TdcrError(
            f"{path}: column position_mm must hold the tracked coordinates, at least one; {REWRITE}"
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
