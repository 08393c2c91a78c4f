"""The NARX model (thesis §3.3.4): NumPy inference, its simulators and a portable file.

The network's parts (structure, normalisation, weights, regressors) are in
:mod:`tdcr.sysid.network`: ``y[t] = W2 · relu(W1 · z[t] + b1) + b2`` with the regressor
``z[t] = [u[t-d] for d in input_delays] + [y[t-d] for d in feedback_delays]``, everything
min–max normalised to 0..1 with the training run's extrema. The widths come from the data
(:attr:`NarxStructure.n_inputs` / ``n_outputs``), their names and units from the recording
(:attr:`NarxModel.channels`): for the endoscope 2 inputs (motor A and B commands) and 3
outputs (tip x, y, z); any other system (a two-section robot with 4 inputs, a single-input
single-output plant) uses the same code. Input delay 1 is
the command sent right after reading ``t - 1``, i.e. the one that produced reading ``t``
(MATLAB's ``narxnet`` convention).

Two simulators: :class:`NarxSimulator` steps one environment, :class:`BatchNarxSimulator`
steps many at once; both need only NumPy. The model file is a NumPy ``.npz`` (loaded with
``allow_pickle=False``) holding the weights and a JSON string with delays, normalisation,
training metadata and metrics.
"""

from __future__ import annotations

import io
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tdcr import __version__
from tdcr.errors import TdcrError
from tdcr.io import check_finite_arrays, read_npz, write_bytes_atomic
from tdcr.plant.coordinates import Workspace
from tdcr.plant.interface import Channel, Channels
from tdcr.sysid.network import NarxStructure, NarxWeights, Normaliser, regressor_matrix

MODEL_FORMAT = "tdcr-narx"
MODEL_FORMAT_VERSION = 1
REMEDY = "re-run `tdcr sysid identify`"


class ModelFileError(TdcrError):
    """A model file is unreadable, of another version, or misses fields."""


@dataclass
class NarxModel:
    """A trained NARX model with everything needed to use it."""

    structure: NarxStructure
    normaliser: Normaliser
    weights: NarxWeights
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        widths = (self.normaliser.n_inputs, self.normaliser.n_outputs)
        if widths != (self.structure.n_inputs, self.structure.n_outputs):
            raise ValueError(
                f"the normaliser has {widths[0]} inputs and {widths[1]} outputs but the structure "
                f"{self.structure.n_inputs} and {self.structure.n_outputs}"
            )
        channels = self.channels  # a malformed or mis-sized description is refused here
        if (channels.n_commands, channels.n_outputs) != widths:
            raise ValueError(
                f"the channels name {channels.n_commands} inputs and {channels.n_outputs} outputs but the "
                f"network has {widths[0]} and {widths[1]}"
            )

    # --- prediction -----------------------------------------------------------------------
    @property
    def channels(self) -> Channels:
        """Names and units of the model's inputs and outputs: the recording's it was identified
        from (``metadata["channels"]``), or ``u1…``/``y1…`` without units for a model fitted
        from plain arrays (then without tendons)."""
        stored = self.metadata.get("channels")
        if stored is not None:
            return Channels.from_dict(stored)
        n_u, n_y = self.structure.n_inputs, self.structure.n_outputs
        return Channels(
            commands=tuple(Channel(f"u{i + 1}", "") for i in range(n_u)),
            tendons=(),
            outputs=tuple(Channel(f"y{i + 1}", "") for i in range(n_y)),
        )

    def one_step_mm(self, commands_mm: np.ndarray, positions_mm: np.ndarray) -> np.ndarray:
        """One-step-ahead predictions (mm) for t = max_delay..T-1 from measured data."""
        z = regressor_matrix(self.structure, self.normaliser.u(commands_mm), self.normaliser.y(positions_mm))
        return self.normaliser.y_mm(self.weights.forward(z))

    def free_run_mm(self, commands_mm: np.ndarray, initial_positions_mm: np.ndarray) -> np.ndarray:
        """Free-run (parallel) prediction of positions for the whole command sequence.

        The first ``max_delay`` positions are the measured ``initial_positions_mm`` (seeds);
        the rest are the model's own, fed back. Returns (T, n_outputs) mm.
        """
        seeds = self.structure.max_delay
        if len(initial_positions_mm) < seeds:
            raise ValueError(
                f"need {seeds} initial positions to seed the delays. Got {len(initial_positions_mm)}"
            )
        simulator = NarxSimulator(self)
        simulator.reset(commands_mm[: seeds - 1], initial_positions_mm[:seeds])
        predicted = [np.asarray(p, dtype=float) for p in initial_positions_mm[:seeds]]
        for command in commands_mm[seeds - 1 : -1]:
            predicted.append(simulator.step(command))
        return np.array(predicted)

    # --- persistence ----------------------------------------------------------------------
    def save(self, path: Path) -> None:
        """Write ``path`` (.npz: weights + JSON metadata), atomically."""
        meta = {
            "format": MODEL_FORMAT,
            "format_version": MODEL_FORMAT_VERSION,
            "tdcr_version": __version__,
            "structure": {**asdict(self.structure)},
            "normaliser": self.normaliser.to_dict(),
            "metadata": self.metadata,
        }
        buffer = io.BytesIO()
        np.savez(
            buffer,
            w1=self.weights.w1,
            b1=self.weights.b1,
            w2=self.weights.w2,
            b2=self.weights.b2,
            meta=np.array(json.dumps(meta)),
        )
        write_bytes_atomic(Path(path), buffer.getvalue())

    @classmethod
    def load(cls, path: Path) -> NarxModel:
        """Read a model file; errors name the file and what is wrong with it."""
        path = Path(path)
        arrays, meta = read_npz(path, ("w1", "b1", "w2", "b2"), "NARX model file", REMEDY, ModelFileError)
        if meta.get("format") != MODEL_FORMAT:
            raise ModelFileError(f"{path}: not a {MODEL_FORMAT} file")
        if meta.get("format_version") != MODEL_FORMAT_VERSION:
            raise ModelFileError(
                f"{path}: model format version {meta.get('format_version')!r}; this tdcr reads "
                f"{MODEL_FORMAT_VERSION}. Re-identify the model with this version"
            )
        try:
            structure_data = meta["structure"]
            structure = NarxStructure(
                input_delays=tuple(structure_data["input_delays"]),
                feedback_delays=tuple(structure_data["feedback_delays"]),
                hidden=int(structure_data["hidden"]),
                n_inputs=int(structure_data["n_inputs"]),
                n_outputs=int(structure_data["n_outputs"]),
            )
            normaliser = Normaliser.from_dict(meta["normaliser"])
        except (KeyError, TypeError, ValueError) as error:
            raise ModelFileError(f"{path}: model metadata misses or has a bad field ({error})") from error
        weights = _checked_weights(path, arrays, structure)
        metadata = meta.get("metadata", {})
        if not isinstance(metadata, dict):
            kind = type(metadata).__name__
            raise ModelFileError(f"{path}: metadata's 'metadata' is a JSON {kind}, not an object")
        try:
            return cls(structure, normaliser, weights, metadata)
        except ValueError as error:
            raise ModelFileError(f"{path}: {error}") from error


def _checked_weights(path: Path, arrays: dict[str, np.ndarray], structure: NarxStructure) -> NarxWeights:
    """The file's weights, each of the shape ``structure`` implies, real numbers, all finite
    (a NaN weight would give NaN predictions everywhere it is used)."""
    hidden, outputs = structure.hidden, structure.n_outputs
    shapes = {
        "w1": (hidden, structure.n_regressors),
        "b1": (hidden,),
        "w2": (outputs, hidden),
        "b2": (outputs,),
    }
    for name, shape in shapes.items():
        if arrays[name].shape != shape:
            raise ModelFileError(
                f"{path}: weight {name} has shape {arrays[name].shape}; the delays and widths in its "
                f"metadata need {shape}; {REMEDY}"
            )
    check_finite_arrays(path, {f"weight {name}": arrays[name] for name in shapes}, ModelFileError)
    return NarxWeights(*(arrays[name].astype(float) for name in shapes))


def full_layout_weights(model: NarxModel) -> np.ndarray:
    """W1 re-indexed onto the full delay line ``[u[t-1..t-D], y[t-1..t-D]]`` (D = max delay).

    Columns of delays the model does not use stay zero, so the simulators can shift one
    contiguous delay line in place whatever the delays are.
    """
    structure, depth = model.structure, model.structure.max_delay
    n_u, n_y = structure.n_inputs, structure.n_outputs
    columns = [(d - 1) * n_u + c for d in structure.input_delays for c in range(n_u)]
    columns += [n_u * depth + (d - 1) * n_y + c for d in structure.feedback_delays for c in range(n_y)]
    full = np.zeros((structure.hidden, (n_u + n_y) * depth))
    full[:, columns] = model.weights.w1
    return full


class DelayLine:
    """Shared state of the simulators: the full-layout delay line, one column per environment.

    Stored as ((n_inputs + n_outputs)·D, n) so that shifting the line is a move of contiguous rows.
    """

    def __init__(self, model: NarxModel, n: int) -> None:
        self.model = model
        self.depth = model.structure.max_delay
        self.inputs, self.outputs = model.structure.n_inputs, model.structure.n_outputs
        self.n_u = self.inputs * self.depth
        self.line = np.zeros(((self.inputs + self.outputs) * self.depth, n))
        self._w1 = full_layout_weights(model)
        self._b1 = model.weights.b1[:, None].copy()
        self._w2 = model.weights.w2.copy()
        self._b2 = model.weights.b2[:, None].copy()
        self._hidden = np.zeros((model.structure.hidden, n))
        self._output = np.zeros((self.outputs, n))
        norm = model.normaliser
        self._u_offset, self._u_scale = norm.u_min[:, None], 1.0 / (norm.u_max - norm.u_min)[:, None]
        self._y_offset, self._y_scale = norm.y_min, norm.y_max - norm.y_min

    def seed(self, commands_mm: np.ndarray, positions_mm: np.ndarray, index) -> None:
        """Commands (k, D-1, n_u) and positions (k, D, n_y), oldest first, for columns ``index``."""
        norm = self.model.normaliser
        commands = norm.u(np.asarray(commands_mm, dtype=float))[..., ::-1, :]
        positions = norm.y(np.asarray(positions_mm, dtype=float))[..., ::-1, :]
        column = np.zeros((*commands.shape[:-2], self.line.shape[0]))
        # Commands newest first in slots 0..D-2; advance() shifts them back one slot and
        # writes the new command into slot 0.
        column[..., : self.n_u - self.inputs] = commands.reshape(*commands.shape[:-2], -1)
        column[..., self.n_u :] = positions.reshape(*positions.shape[:-2], -1)
        self.line[:, index] = column.T

    def advance(self, commands_mm: np.ndarray, offset: np.ndarray | None = None) -> np.ndarray:
        """Shift the commands (n, n_u) in, predict, shift the predictions in; positions (n, n_y) mm.

        ``offset`` (n, n_y), normalised, is added to the predictions before they are fed back:
        a constant state disturbance (offset-free MPC's model of the plant–model mismatch).
        """
        line, n_u, inputs, outputs = self.line, self.n_u, self.inputs, self.outputs
        line[inputs:n_u] = line[: n_u - inputs]
        np.multiply(np.subtract(commands_mm.T, self._u_offset), self._u_scale, out=line[:inputs])
        np.dot(self._w1, line, out=self._hidden)
        self._hidden += self._b1
        np.maximum(self._hidden, 0.0, out=self._hidden)
        np.dot(self._w2, self._hidden, out=self._output)
        self._output += self._b2
        if offset is not None:
            self._output += offset.T
        line[n_u + outputs :] = line[n_u:-outputs]
        line[n_u : n_u + outputs] = self._output
        return self._y_offset + self._output.T * self._y_scale


class NarxSimulator:
    """Steps one environment: give it a command (mm), get the next tip position (mm).

    :meth:`reset` seeds the delay line with the last ``max_delay`` positions and the
    ``max_delay - 1`` commands sent between them (oldest first); the next :meth:`step`
    gives the command sent after the newest position. Only NumPy, no allocation per step
    but the returned position.
    """

    def __init__(self, model: NarxModel) -> None:
        self.model = model
        self._line = DelayLine(model, 1)

    def reset(self, commands_mm: np.ndarray, positions_mm: np.ndarray) -> None:
        """Seed with ``max_delay - 1`` past commands and ``max_delay`` past positions (oldest first)."""
        depth = self._line.depth
        if len(commands_mm) < depth - 1 or len(positions_mm) < depth:
            raise ValueError(f"reset needs {depth - 1} past commands and {depth} past positions")
        commands = np.asarray(commands_mm, dtype=float)[len(commands_mm) - (depth - 1) :].reshape(
            depth - 1, self._line.inputs
        )
        self._line.seed(commands[None], np.asarray(positions_mm, dtype=float)[-depth:][None], [0])

    def step(self, command_mm: np.ndarray) -> np.ndarray:
        """Apply ``command_mm`` (the endoscope: tendons A, B); return the predicted next output (mm)."""
        return self._line.advance(np.asarray(command_mm, dtype=float)[None, :])[0]


class BatchNarxSimulator:
    """Steps ``n`` environments at once (one matrix product per layer per step)."""

    def __init__(self, model: NarxModel, n: int) -> None:
        self.model = model
        self.n = n
        self._line = DelayLine(model, n)

    def reset(
        self, commands_mm: np.ndarray, positions_mm: np.ndarray, index: np.ndarray | slice = slice(None)
    ) -> None:
        """Seed environments ``index``: commands (..., D - 1, n_u) and positions (..., D, n_y)."""
        self._line.seed(commands_mm, positions_mm, index)

    def step(self, commands_mm: np.ndarray, offset: np.ndarray | None = None) -> np.ndarray:
        """Commands (n, n_u) mm → next outputs (n, n_y) mm; ``offset`` as in :meth:`DelayLine.advance`."""
        return self._line.advance(np.asarray(commands_mm, dtype=float), offset)


def rest_position_mm(model: NarxModel) -> np.ndarray:
    """The rest position the model was identified from (first sample of its run)."""
    rest = model.metadata.get("rest_position_mm")
    if rest is None:
        return (model.normaliser.y_min + model.normaliser.y_max) / 2
    return np.asarray(rest, dtype=float)


def settled_history(
    model: NarxModel, command_mm: np.ndarray, settle_steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """Commands (D-1, n_u) and positions (D, n_y) after holding ``command_mm`` for ``settle_steps``
    from the rest position: the seed of a simulator started "settled at" that command."""
    commands, positions = settled_histories(model, np.asarray(command_mm, dtype=float)[None], settle_steps)
    return commands[0], positions[0]


def settled_histories(
    model: NarxModel, commands_mm: np.ndarray, settle_steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`settled_history` for ``k`` commands (k, n_u) at once: (k, D-1, n_u), (k, D, n_y)."""
    depth = model.structure.max_delay
    commands = np.asarray(commands_mm, dtype=float).reshape(-1, model.structure.n_inputs)
    rest = rest_position_mm(model)
    simulator = BatchNarxSimulator(model, len(commands))
    simulator.reset(
        np.zeros((len(commands), depth - 1, model.structure.n_inputs)),
        np.tile(rest, (len(commands), depth, 1)),
    )
    positions = [np.tile(rest, (len(commands), 1))] * depth
    for _ in range(settle_steps):
        positions.append(simulator.step(commands))
    return np.repeat(commands[:, None], depth - 1, axis=1), np.stack(positions[-depth:], axis=1)


def model_workspace(model: NarxModel) -> Workspace:
    """Normalised coordinates for a model: the plant's workspace recorded with its training
    run, or (older models) the extrema of the training run."""
    workspace_mm = model.metadata.get("workspace_mm")
    if workspace_mm:
        return Workspace.from_dict(workspace_mm)
    return Workspace(model.normaliser.y_min, model.normaliser.y_max, model.channels.output_names)
