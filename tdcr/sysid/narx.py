"""The NARX network (thesis §3.3.4): NumPy inference, normalisation, and a portable file.

``y[t] = W2 · relu(W1 · z[t] + b1) + b2`` with the regressor
``z[t] = [u[t-d] for d in input_delays] + [y[t-d] for d in feedback_delays]``, everything
min–max normalised to 0..1 with the training run's extrema. The widths come from the data
(:attr:`NarxStructure.n_inputs` / ``n_outputs``): for the endoscope 2 inputs (tendon A and B
commands) and 3 outputs (tip x, y, z), the defaults; any other system (a two-segment robot
with 4 inputs, a single-input single-output plant) uses the same code. Input delay 1 is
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
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tdcr import __version__
from tdcr.errors import TdcrError
from tdcr.io import write_bytes_atomic
from tdcr.plant.coordinates import Workspace

MODEL_FORMAT = "tdcr-narx"
MODEL_FORMAT_VERSION = 1
N_INPUTS = 2
"""The endoscope's inputs (tendon pairs A and B): the default width of a model's input."""
N_OUTPUTS = 3
"""The endoscope's outputs (tip x, y, z): the default width of a model's output."""


class ModelFileError(TdcrError):
    """A model file is unreadable, of another version, or misses fields."""


@dataclass(frozen=True)
class NarxStructure:
    """Delays and size of the network."""

    input_delays: tuple[int, ...] = tuple(range(1, 11))
    """Delays (samples) of the tendon commands in the regressor (thesis: 1..10)."""
    feedback_delays: tuple[int, ...] = tuple(range(1, 11))
    """Delays (samples) of the tip position fed back (thesis: 1..10)."""
    hidden: int = 20
    """ReLU units in the hidden layer (thesis: 20)."""
    n_inputs: int = N_INPUTS
    """Input channels u (the endoscope: 2 tendon commands); set from the data when fitting."""
    n_outputs: int = N_OUTPUTS
    """Output channels y (the endoscope: tip x, y, z); set from the data when fitting."""

    def __post_init__(self) -> None:
        for name in ("input_delays", "feedback_delays"):
            delays = getattr(self, name)
            if not delays or any((not isinstance(d, int | np.integer)) or d < 1 for d in delays):
                raise ValueError(f"{name} must be a non-empty list of integers >= 1. Got {delays!r}")
            if len(set(delays)) != len(delays):
                raise ValueError(f"{name} must not repeat a delay. Got {delays!r}")
        for name in ("hidden", "n_inputs", "n_outputs"):
            value = getattr(self, name)
            if not isinstance(value, int | np.integer) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1. Got {value!r}")

    @property
    def max_delay(self) -> int:
        return max(max(self.input_delays), max(self.feedback_delays))

    @property
    def n_regressors(self) -> int:
        return self.n_inputs * len(self.input_delays) + self.n_outputs * len(self.feedback_delays)

    @property
    def n_parameters(self) -> int:
        return self.hidden * (self.n_regressors + 1) + self.n_outputs * (self.hidden + 1)


def _float_array(value: object, name: str) -> np.ndarray:
    """``value`` as a float array, or a ``ValueError`` naming ``name``."""
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be numbers. Got {type(value).__name__}: {error}") from error


def _unit_above(low: np.ndarray) -> np.ndarray:
    """``low + 1``, or the next float above ``low`` where adding 1 is lost to rounding."""
    return np.maximum(low + 1.0, np.nextafter(low, np.inf))


@dataclass(frozen=True)
class Normaliser:
    """Min–max scaling of inputs (mm) and outputs (mm) to 0..1.

    Built only from finite extrema with ``max > min`` per channel, as many channels as the
    data has (the endoscope: 2 inputs, 3 outputs); anything else is refused with a
    ``ValueError`` naming the field.
    """

    u_min: np.ndarray
    u_max: np.ndarray
    y_min: np.ndarray
    y_max: np.ndarray

    def __post_init__(self) -> None:
        for name in ("u_min", "u_max", "y_min", "y_max"):
            value = getattr(self, name)
            array = _float_array(value, f"normaliser {name}")
            if array.ndim != 1 or len(array) == 0 or not np.all(np.isfinite(array)):
                raise ValueError(
                    f"normaliser {name} must be a non-empty list of finite numbers. Got {value!r}"
                )
            object.__setattr__(self, name, array)
        for low, high in (("u_min", "u_max"), ("y_min", "y_max")):
            sizes = len(getattr(self, low)), len(getattr(self, high))
            if sizes[0] != sizes[1]:
                raise ValueError(
                    f"normaliser {low}/{high}: {low} has {sizes[0]} numbers and {high} {sizes[1]}; "
                    "give one per channel in both"
                )
        for low, high in (("u_min", "u_max"), ("y_min", "y_max")):
            span = getattr(self, high) - getattr(self, low)
            if not np.all((span > 0) & np.isfinite(span)):
                raise ValueError(f"normaliser {high} must exceed {low} by a finite span on every channel")

    @property
    def n_inputs(self) -> int:
        return len(self.u_min)

    @property
    def n_outputs(self) -> int:
        return len(self.y_min)

    @classmethod
    def fit(cls, commands_mm: np.ndarray, positions_mm: np.ndarray) -> Normaliser:
        """Extrema of a training run; a constant channel gets a unit span (no division by 0).

        ``commands_mm`` (T, n_u) and ``positions_mm`` (T, n_y), T >= 1, finite.
        """
        commands_mm = _float_array(commands_mm, "commands")
        positions_mm = _float_array(positions_mm, "positions")
        if commands_mm.ndim != 2 or commands_mm.shape[1] == 0 or len(commands_mm) == 0:
            raise ValueError(f"commands must be (T >= 1, n_u >= 1). Got shape {commands_mm.shape}")
        if positions_mm.ndim != 2 or len(positions_mm) != len(commands_mm) or positions_mm.shape[1] == 0:
            raise ValueError(
                f"positions must be ({len(commands_mm)}, n_y >= 1), one row per command. "
                f"Got shape {positions_mm.shape}"
            )
        if not (np.all(np.isfinite(commands_mm)) and np.all(np.isfinite(positions_mm))):
            raise ValueError("commands and positions must be finite (repair the recording first)")
        u_min, u_max = commands_mm.min(axis=0), commands_mm.max(axis=0)
        y_min, y_max = positions_mm.min(axis=0), positions_mm.max(axis=0)
        u_max = np.where(u_max > u_min, u_max, _unit_above(u_min))
        y_max = np.where(y_max > y_min, y_max, _unit_above(y_min))
        return cls(u_min, u_max, y_min, y_max)

    def u(self, commands_mm: np.ndarray) -> np.ndarray:
        return (commands_mm - self.u_min) / (self.u_max - self.u_min)

    def y(self, positions_mm: np.ndarray) -> np.ndarray:
        return (positions_mm - self.y_min) / (self.y_max - self.y_min)

    def y_mm(self, normalised: np.ndarray) -> np.ndarray:
        return self.y_min + normalised * (self.y_max - self.y_min)

    @property
    def y_range_mm(self) -> np.ndarray:
        return self.y_max - self.y_min

    def to_dict(self) -> dict[str, list[float]]:
        return {name: getattr(self, name).tolist() for name in ("u_min", "u_max", "y_min", "y_max")}

    @classmethod
    def from_dict(cls, data: dict[str, list[float]]) -> Normaliser:
        """Undo :meth:`to_dict`; missing or unknown fields are a ``ValueError``."""
        names = {"u_min", "u_max", "y_min", "y_max"}
        if not isinstance(data, dict) or data.keys() != names:
            keys = sorted(data) if isinstance(data, dict) else type(data).__name__
            raise ValueError(f"normaliser needs exactly the fields {sorted(names)}. Got {keys}")
        return cls(**data)


@dataclass
class NarxWeights:
    """The network's parameters; ``flat``/``from_flat`` give the order LM works in."""

    w1: np.ndarray
    b1: np.ndarray
    w2: np.ndarray
    b2: np.ndarray

    @classmethod
    def initial(cls, structure: NarxStructure, rng: np.random.Generator) -> NarxWeights:
        """He-initialised hidden layer with a small positive bias (units start alive)."""
        n_in, hidden = structure.n_regressors, structure.hidden
        return cls(
            w1=rng.normal(0.0, np.sqrt(2.0 / n_in), (hidden, n_in)),
            b1=np.full(hidden, 0.1),
            w2=rng.normal(0.0, np.sqrt(1.0 / hidden), (structure.n_outputs, hidden)),
            b2=np.full(structure.n_outputs, 0.5),
        )

    @property
    def flat(self) -> np.ndarray:
        return np.concatenate([self.w1.ravel(), self.b1, self.w2.ravel(), self.b2])

    @classmethod
    def from_flat(cls, theta: np.ndarray, structure: NarxStructure) -> NarxWeights:
        n_in, hidden = structure.n_regressors, structure.hidden
        sizes = np.cumsum([hidden * n_in, hidden, structure.n_outputs * hidden])
        return cls(
            w1=theta[: sizes[0]].reshape(hidden, n_in),
            b1=theta[sizes[0] : sizes[1]],
            w2=theta[sizes[1] : sizes[2]].reshape(structure.n_outputs, hidden),
            b2=theta[sizes[2] :],
        )

    def forward(self, regressors: np.ndarray) -> np.ndarray:
        """Outputs for a (..., n_regressors) array of regressors."""
        return np.maximum(regressors @ self.w1.T + self.b1, 0.0) @ self.w2.T + self.b2


def regressor_matrix(structure: NarxStructure, u: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Series-parallel regressors for t = max_delay..T-1 from measured (normalised) u, y."""
    start, length = structure.max_delay, len(u)
    parts = [u[start - d : length - d] for d in structure.input_delays]
    parts += [y[start - d : length - d] for d in structure.feedback_delays]
    return np.concatenate(parts, axis=1)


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

    # --- prediction -----------------------------------------------------------------------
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
        try:
            with np.load(path, allow_pickle=False) as archive:
                arrays = {name: archive[name] for name in archive.files}
        except FileNotFoundError:
            raise
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:  # empty or truncated
            raise ModelFileError(
                f"{path}: not a readable NARX model file ({type(error).__name__}: {error}); "
                "re-run `tdcr sysid identify`"
            ) from error
        missing = [name for name in ("w1", "b1", "w2", "b2", "meta") if name not in arrays]
        if missing:
            raise ModelFileError(f"{path}: model file misses {missing}; re-run `tdcr sysid identify`")
        try:
            meta = json.loads(str(arrays["meta"]))
        except json.JSONDecodeError as error:
            raise ModelFileError(f"{path}: metadata is not JSON ({error})") from error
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
                # Files written before the widths were stored are the endoscope's.
                n_inputs=int(structure_data.get("n_inputs", N_INPUTS)),
                n_outputs=int(structure_data.get("n_outputs", N_OUTPUTS)),
            )
            normaliser = Normaliser.from_dict(meta["normaliser"])
        except (KeyError, TypeError, ValueError) as error:
            raise ModelFileError(f"{path}: model metadata misses or has a bad field ({error})") from error
        weights = NarxWeights(arrays["w1"], arrays["b1"], arrays["w2"], arrays["b2"])
        expected = (structure.hidden, structure.n_regressors)
        if weights.w1.shape != expected or weights.w2.shape != (structure.n_outputs, structure.hidden):
            raise ModelFileError(
                f"{path}: weight shapes {weights.w1.shape} do not match the delays {expected}"
            )
        try:
            return cls(structure, normaliser, weights, meta.get("metadata", {}))
        except ValueError as error:
            raise ModelFileError(f"{path}: {error}") from error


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
    return Workspace(model.normaliser.y_min, model.normaliser.y_max)
