"""Property tests (hypothesis): env stepping and NARX normalisation never crash unhandled.

Whatever an agent sends, the env either steps, with a finite observation inside its
observation space, or raises a ``ValueError`` and sends nothing. The normaliser round
trips and refuses bad extrema, data and files with a ``ValueError``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from tdcr.envs import LocalTask, NarxBackend, PlantBackend, ReachEnv
from tdcr.plant import MujocoTwin
from tdcr.plant.safety import SafePlant
from tdcr.sysid.network import Normaliser
from tdcr.sysid.synthetic import linear_narx

GOAL = np.array([20.0, -10.0, -185.0])
PROPERTY = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
"""For the env tests: the module-scoped env is meant to carry its state across examples."""
ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True, width=64)
EXTREME = st.one_of(
    st.floats(min_value=-1e300, max_value=1e300),
    st.sampled_from([np.nan, np.inf, -np.inf, 2.0**53]),
)
"""Finite values (spans stay finite), NaN, ±inf and a value where x + 1 == x in float64."""
FINITE = st.floats(min_value=-1e300, max_value=1e300, allow_nan=False, allow_infinity=False)


@pytest.fixture(scope="module", params=["model", "twin"])
def env(request) -> ReachEnv:
    backend = (
        NarxBackend(linear_narx()) if request.param == "model" else PlantBackend(SafePlant(MujocoTwin()))
    )
    environment = ReachEnv(backend, LocalTask(GOAL))
    environment.reset(seed=0)
    return environment


def assert_rejected_and_nothing_sent(env: ReachEnv, action) -> None:
    before = env._step, env._frames.copy()
    with pytest.raises(ValueError, match="action must be"):
        env.step(action)
    assert env._step == before[0]
    np.testing.assert_array_equal(env._frames, before[1])


@PROPERTY
@given(action=hnp.arrays(np.float64, 2, elements=FINITE))
def test_finite_actions_step_inside_the_observation_space(env, action):
    observation, reward, terminated, truncated, info = env.step(action)
    assert env.observation_space.contains(observation)
    assert np.all(np.isfinite(observation)) and np.isfinite(reward) and np.isfinite(info["error_mm"])
    # The newest frame carries the action actually applied: clipped to [-1, 1].
    np.testing.assert_array_equal(observation[3:5], np.clip(action, -1, 1).astype(np.float32))
    assert not terminated and not truncated


@PROPERTY
@given(
    bad=st.sampled_from([np.nan, np.inf, -np.inf]),
    other=ANY_FLOAT,
    bad_first=st.booleans(),
    dtype=st.sampled_from([np.float64, np.float32]),
)
def test_non_finite_actions_are_refused(env, bad, other, bad_first, dtype):
    assert_rejected_and_nothing_sent(env, np.array([bad, other] if bad_first else [other, bad], dtype=dtype))


@PROPERTY
@given(
    action=hnp.arrays(
        st.sampled_from([np.float64, np.float32, np.int64]),
        hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=4).filter(
            lambda shape: int(np.prod(shape)) != 2
        ),
    )
)
def test_actions_of_another_size_are_refused(env, action):
    assert_rejected_and_nothing_sent(env, action)


@PROPERTY
@given(
    action=st.one_of(
        st.none(),
        st.text("abxyz_", max_size=4),
        st.dictionaries(st.text(max_size=2), ANY_FLOAT, max_size=2),
        st.lists(
            st.one_of(st.text("abxyz_", min_size=1, max_size=3), st.none(), st.complex_numbers()),
            min_size=2,
            max_size=2,
        ),
    )
)
def test_non_numeric_actions_are_refused(env, action):
    assert_rejected_and_nothing_sent(env, action)


@st.composite
def runs(draw):
    """Commands (T, 2) and positions (T, 3) of one run, T >= 1, finite and within ±1e6 mm."""
    length = draw(st.integers(1, 30))
    elements = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)
    return tuple(draw(hnp.arrays(np.float64, (length, columns), elements=elements)) for columns in (2, 3))


@settings(max_examples=100, deadline=None)
@given(run=runs())
def test_normaliser_round_trips(run):
    commands, positions = run
    norm = Normaliser.fit(commands, positions)
    scaled = norm.u(commands)
    assert np.all(scaled >= 0) and np.all(scaled <= 1)
    span = norm.y_max - norm.y_min
    np.testing.assert_allclose(norm.y_mm(norm.y(positions)), positions, rtol=0, atol=1e-9 * span.max())
    again = Normaliser.from_dict(json.loads(json.dumps(norm.to_dict())))
    for name in ("u_min", "u_max", "y_min", "y_max"):
        np.testing.assert_array_equal(getattr(again, name), getattr(norm, name))


@settings(max_examples=100, deadline=None)
@given(
    commands=hnp.arrays(np.float64, st.tuples(st.integers(1, 10), st.just(2)), elements=EXTREME),
    positions=hnp.arrays(np.float64, st.tuples(st.integers(1, 10), st.just(3)), elements=EXTREME),
)
def test_normaliser_fit_refuses_non_finite_or_mismatched_data(commands, positions):
    if len(commands) == len(positions) and np.all(np.isfinite(commands)) and np.all(np.isfinite(positions)):
        norm = Normaliser.fit(commands, positions)
        assert np.all(norm.u_max > norm.u_min) and np.all(norm.y_max > norm.y_min)
        return
    with pytest.raises(ValueError, match="must be"):
        Normaliser.fit(commands, positions)


@pytest.mark.parametrize(
    "commands, positions",
    [(np.zeros((0, 2)), np.zeros((0, 3))), (np.zeros(2), np.zeros(3)), (np.zeros((4, 0)), np.zeros((4, 3)))],
)
def test_normaliser_fit_refuses_empty_or_misshaped_data(commands, positions):
    with pytest.raises(ValueError, match="must be"):
        Normaliser.fit(commands, positions)


GOOD = {
    "u_min": [-8.0, -8.0],
    "u_max": [8.0, 8.0],
    "y_min": [-70.0, -70.0, -200.0],
    "y_max": [70.0, 70.0, -160.0],
}


@settings(max_examples=100, deadline=None)
@given(
    field=st.sampled_from(sorted(GOOD)),
    value=st.one_of(
        st.lists(ANY_FLOAT, max_size=4),
        st.text(max_size=3),
        st.none(),
        st.dictionaries(st.text(max_size=2), st.integers(), max_size=2),
    ),
)
def test_normaliser_from_dict_either_loads_the_field_or_refuses_it(field, value):
    try:
        norm = Normaliser.from_dict({**GOOD, field: value})
    except ValueError as error:
        # The message names the field (a width mismatch names both fields of the pair).
        assert (str(error).startswith("normaliser") and field in str(error)) or "must exceed" in str(error)
        return
    np.testing.assert_array_equal(getattr(norm, field), value)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("u_min", [-8.0, float("nan")], "u_min must be a non-empty list of finite numbers"),
        ("y_max", [70.0, 70.0], "y_min has 3 numbers and y_max 2"),
        ("u_max", "8", "u_max must be a non-empty list of finite numbers"),
        ("u_max", ["a", "b"], "u_max must be numbers"),
        ("y_min", [-70.0, 70.0, -200.0], "y_max must exceed y_min"),
    ],
)
def test_normaliser_from_dict_says_which_field_is_bad(field, value, message):
    with pytest.raises(ValueError, match=message):
        Normaliser.from_dict({**GOOD, field: value})


@pytest.mark.parametrize("data", [{}, {**GOOD, "extra": [1.0]}, [1, 2], None])
def test_normaliser_from_dict_names_missing_or_unknown_fields(data):
    with pytest.raises(ValueError, match="exactly the fields"):
        Normaliser.from_dict(data)
