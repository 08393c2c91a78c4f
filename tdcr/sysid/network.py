"""The NARX network's parts (thesis §3.3.4): its structure (delays, widths), the min–max
normalisation, the weights with their forward pass, and the series-parallel regressors.

``y[t] = W2 · relu(W1 · z[t] + b1) + b2`` with the regressor
``z[t] = [u[t-d] for d in input_delays] + [y[t-d] for d in feedback_delays]``, everything
normalised to 0..1. The widths come from the data (a structure is fitted with none and gets
the recording's).
:mod:`tdcr.sysid.narx` assembles them into a model, its file and its simulators.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class NarxStructure:
    """Delays and size of the network."""

    input_delays: tuple[int, ...] = tuple(range(1, 11))
    """Delays (samples) of the tendon commands in the regressor (thesis: 1..10)."""
    feedback_delays: tuple[int, ...] = tuple(range(1, 11))
    """Delays (samples) of the tip position fed back (thesis: 1..10)."""
    hidden: int = 20
    """ReLU units in the hidden layer (thesis: 20)."""
    n_inputs: int | None = None
    """Input channels u (the endoscope: 2 motor commands); None until set from the data."""
    n_outputs: int | None = None
    """Output channels y (the endoscope: tip x, y, z); None until set from the data."""

    def __post_init__(self) -> None:
        for name in ("input_delays", "feedback_delays"):
            delays = getattr(self, name)
            if not delays or any((not isinstance(d, int | np.integer)) or d < 1 for d in delays):
                raise ValueError(f"{name} must be a non-empty list of integers >= 1. Got {delays!r}")
            if len(set(delays)) != len(delays):
                raise ValueError(f"{name} must not repeat a delay. Got {delays!r}")
        for name in ("hidden", "n_inputs", "n_outputs"):
            value = getattr(self, name)
            if value is None and name != "hidden":
                continue
            if not isinstance(value, int | np.integer) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1. Got {value!r}")

    def _widths(self) -> tuple[int, int]:
        if self.n_inputs is None or self.n_outputs is None:
            raise ValueError("the structure has no widths yet: they are set from the data when fitting")
        return self.n_inputs, self.n_outputs

    @property
    def max_delay(self) -> int:
        return max(max(self.input_delays), max(self.feedback_delays))

    @property
    def n_regressors(self) -> int:
        n_inputs, n_outputs = self._widths()
        return n_inputs * len(self.input_delays) + n_outputs * len(self.feedback_delays)

    @property
    def n_parameters(self) -> int:
        return self.hidden * (self.n_regressors + 1) + self._widths()[1] * (self.hidden + 1)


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
