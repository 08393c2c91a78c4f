"""MPC and its controller files take their widths from the model (tdcr.control): four motors
against the analytic optimum, and a controller of other widths refused in one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tdcr.cli import main
from tdcr.control import FrameLayout, MpcConfig, MpcController, WidthError
from tdcr.control.config import default_tracking_weights
from tdcr.control.controller_file import load_mpc_controller, save_mpc_controller
from tdcr.envs import LocalTask, NarxBackend, ReachEnv
from tdcr.policies.policy_file import check_controller
from tdcr.sysid.synthetic import linear_narx

GAIN = np.array(
    [
        [1.0, 0.3, 0.0, 0.0],
        [0.0, 1.0, 0.2, 0.0],
        [0.1, 0.0, 1.0, 0.3],
        [0.0, 0.2, 0.0, 1.0],
        [0.5, 0.5, 0.5, 0.5],
    ]
)
"""Static gain (normalised) of a 4-motor, 5-output linear NARX: full column rank, coupled."""
MM_PER_MM = 140 / 16
"""linear_narx with a gain: outputs span ±70 mm, commands ±8 mm, so y_mm = 8.75·G·u_mm."""
WEIGHTS = np.array([1.0, 0.5, 1.0, 2.0, 1.0])
OPTIMUM_MM = np.array([3.1, -2.3, 1.7, -4.2])
"""The command the goal below is built around (inside ±8 mm and reached within the rate limit)."""
MISS_MM = 5.0
"""How far the goal lies off the reachable set, W-orthogonally to it."""


def unreachable_goal() -> np.ndarray:
    """y* + d with Gᵀ·W²·d = 0 (d = W⁻²·z, z ⟂ range(G)), so the weighted least-squares
    steady state min_u ‖W∘(8.75·G·u − goal)‖ is u* = OPTIMUM_MM, missing the goal by ‖d‖."""
    z = np.linalg.qr(GAIN, mode="complete")[0][:, -1]
    d = z / WEIGHTS**2
    return MM_PER_MM * GAIN @ OPTIMUM_MM + MISS_MM * d / np.linalg.norm(d)


def test_mpc_with_four_motors_settles_at_the_weighted_least_squares_optimum():
    """A linear plant whose outputs share one pole: every command change moves the outputs within
    range(G), which is W-orthogonal to the optimum's residual, so holding u* is optimal for any
    horizon, and MPC on the exact model (no disturbance) settles there."""
    model = linear_narx(gain=GAIN)
    goal = unreachable_goal()
    controller = MpcController(model, MpcConfig(horizon=15, tracking_weights=tuple(WEIGHTS)))
    assert (controller.layout.n_commands, controller.layout.n_outputs, controller.layout.goal_width) == (
        4,
        5,
        5,
    )
    env = ReachEnv(NarxBackend(model), LocalTask(goal))
    observation, _ = env.reset(seed=0)
    for _ in range(120):
        action = controller(observation)
        observation, _, _, _, info = env.step(action)
    # The action is float32 in [−1, 1] × 8 mm: its rounding is ≤ 2.4e-7 mm; 1e-5 mm leaves the
    # solver's tolerance room and is 10⁴ times below the unweighted optimum's distance (below).
    np.testing.assert_allclose(action * 8.0, OPTIMUM_MM, atol=1e-5)
    np.testing.assert_allclose(info["position_mm"], MM_PER_MM * GAIN @ OPTIMUM_MM, atol=1e-4)
    assert info["error_mm"] == pytest.approx(MISS_MM, abs=1e-4)
    unweighted = np.linalg.lstsq(MM_PER_MM * GAIN, goal, rcond=None)[0]
    assert np.abs(unweighted - OPTIMUM_MM).max() > 0.1  # the weights decide the optimum
    assert controller.stats.failures == 0 and controller.stats.overruns == 0


def test_tracking_weights_must_have_one_per_goal_coordinate():
    with pytest.raises(
        WidthError, match=r"tracking_weights has 3 weights; the model's goal has 5 coordinates"
    ):
        MpcController(linear_narx(gain=GAIN), MpcConfig(tracking_weights=(1.0, 1.0, 0.2)))


@pytest.mark.parametrize(
    ("goal", "weights"),
    [
        (("x", "y", "z"), (1.0, 1.0, 0.2)),
        (("x", "y"), (1.0, 1.0)),
        (("y1", "y2"), (1.0, 1.0)),
        (("y",), (1.0,)),
    ],
)
def test_default_tracking_weights_let_x_and_y_lead_z(goal, weights):
    """z (along the backbone) weighs 0.2 wherever the goal has it, every other coordinate 1."""
    assert default_tracking_weights(goal) == weights


def test_mpc_resolves_its_default_weights_from_the_models_widths():
    assert MpcController(linear_narx()).config.tracking_weights == (1.0, 1.0, 0.2)
    assert MpcController(linear_narx(gain=GAIN)).config.tracking_weights == (1.0,) * 5  # y1 … y5
    given = MpcConfig(tracking_weights=tuple(WEIGHTS))
    assert MpcController(linear_narx(gain=GAIN), given).config.tracking_weights == tuple(WEIGHTS)


def test_a_four_motor_controller_file_round_trips_and_is_refused_on_the_endoscope(tmp_path):
    model = linear_narx(gain=GAIN)
    model.save(tmp_path / "four.npz")
    config = MpcConfig(horizon=4, iterations=2, tracking_weights=tuple(WEIGHTS))
    path = save_mpc_controller(tmp_path / "four.json", tmp_path / "four.npz", MpcController(model, config))
    payload = json.loads(path.read_text())
    assert payload["channels"]["commands"][3]["name"] == "u4" and list(payload["workspace_mm"]) == [
        f"y{i}" for i in range(1, 6)
    ]
    loaded = load_mpc_controller(path)
    assert loaded.layout == FrameLayout(5, 4, 5)
    four_env = ReachEnv(NarxBackend(model), LocalTask(unreachable_goal()))
    check_controller(loaded, four_env, "four.json")
    endoscope = ReachEnv(NarxBackend(linear_narx()), LocalTask(np.array([0.0, 0.0, -180.0])))
    message = (
        r"controller four.json was made for 4 commands \(u1, u2, u3, u4\), 5 outputs .*; this one has "
        r"2 commands \(A, B\), 3 outputs \(x, y, z\), goal x, y, z; export one"
    )
    with pytest.raises(WidthError, match=message):
        check_controller(loaded, endoscope, "four.json")


def test_a_controller_file_without_channels_is_the_endoscopes_or_refused(tmp_path):
    """Files written before the channels were recorded: read as the endoscope's when their model
    has its widths (as every such file had), refused otherwise."""
    for name, model, weights in (
        ("endoscope", linear_narx(), (1.0, 1.0, 0.2)),
        ("four", linear_narx(gain=GAIN), WEIGHTS),
    ):
        model.save(tmp_path / f"{name}.npz")
        controller = MpcController(model, MpcConfig(horizon=4, tracking_weights=tuple(weights)))
        path = save_mpc_controller(tmp_path / f"{name}.json", tmp_path / f"{name}.npz", controller)
        payload = json.loads(path.read_text())
        del payload["channels"]
        path.write_text(json.dumps(payload))
    assert load_mpc_controller(tmp_path / "endoscope.json").channels.output_names == ("x", "y", "z")
    with pytest.raises(WidthError, match="written before controller files recorded their widths"):
        load_mpc_controller(tmp_path / "four.json")


def test_the_command_line_sets_one_tracking_weight_per_goal_coordinate(tmp_path, capsys):
    linear_narx(gain=GAIN).save(tmp_path / "four.npz")
    export = ["mpc", "export", "--model", str(tmp_path / "four.npz"), "--horizon", "4", "--json"]
    assert main([*export, "--out", str(tmp_path / "default")]) == 0  # one weight per output y1 … y5
    assert json.loads(capsys.readouterr().out)["config"]["tracking_weights"] == [1.0] * 5
    assert main([*export, "--tracking-weights", "1,1,0.2", "--out", str(tmp_path / "three")]) == 2
    assert "tracking_weights has 3 weights; the model's goal has 5 coordinates" in capsys.readouterr().err
    assert main([*export, "--tracking-weights", "1,0.5,1,2,1", "--out", str(tmp_path / "five")]) == 0
    assert json.loads(capsys.readouterr().out)["config"]["tracking_weights"] == [1.0, 0.5, 1.0, 2.0, 1.0]
    assert main([*export, "--tracking-weights", "1,x", "--out", str(tmp_path / "bad")]) == 2
    assert "numbers separated by commas" in capsys.readouterr().err
