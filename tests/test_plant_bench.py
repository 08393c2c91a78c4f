"""The bench's configuration, the one plant factory, and NDI tracker frames → readings
(against scikit-surgerynditracker's documented frame format and its own dummy tracker)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from sksurgerynditracker.nditracker import NDITracker

from tdcr.plant import ConfigError, MujocoTwin, TwinConfig, endoscope_channels
from tdcr.plant.bench_config import BenchConfig, BenchTimeoutError, topic_names
from tdcr.plant.factory import build_plant, plant_config_from, plant_config_from_dict, twin_config_from
from tdcr.plant.ndi import NdiPoseSource, frame_position_mm, registration_matrix

TWO_SECTIONS = Path(__file__).resolve().parents[1] / "examples" / "two_section.json"


def test_a_bench_config_round_trips_through_json_and_the_cli_loader(tmp_path):
    config = BenchConfig(
        seed=3, namespace="/lab", workspace_mm={"x": (-60.0, 60.0), "y": (-60.0, 60.0), "z": (-200.0, -170.0)}
    )
    path = tmp_path / "bench.json"
    config.save(path)
    assert json.loads(path.read_text())["kind"] == "bench"
    assert plant_config_from(path) == config
    assert plant_config_from(path, 7) == BenchConfig.from_dict({**config.to_dict(), "seed": 7})
    assert plant_config_from_dict(config.to_dict()) == config


def test_a_bench_config_is_ros_1_unless_it_says_2():
    """Existing bench files (no ``ros``) stay ROS 1; a ROS 2 one keeps its domain through JSON."""
    assert plant_config_from_dict({"kind": "bench"}).ros == 1
    ros2 = plant_config_from_dict({"kind": "bench", "ros": 2, "domain_id": 0})
    assert (ros2.ros, ros2.domain_id, ros2.master_uri) == (2, 0, None)
    assert plant_config_from_dict(ros2.to_dict()) == ros2
    assert plant_config_from_dict({"kind": "bench", "ros": 2, "domain_id": 232}).domain_id == 232


def test_serve_twin_refuses_the_other_ros_versions_connection(tmp_path, capsys):
    from tdcr.cli import main

    assert main(["bench", "serve-twin", "--domain-id", "3"]) == 2
    assert capsys.readouterr().err.strip() == (
        "error: serve-twin: --domain-id is ROS 2's; give --ros 2, or --master-uri for ROS 1"
    )
    assert main(["bench", "serve-twin", "--ros", "2", "--master-uri", "http://127.0.0.1:1"]) == 2
    assert capsys.readouterr().err.strip() == (
        "error: serve-twin: --master-uri is ROS 1's; give --ros 1, or --domain-id for ROS 2"
    )


def test_twin_configs_load_with_or_without_kind_and_build_the_twin():
    assert plant_config_from_dict({"seed": 2}) == TwinConfig(seed=2)
    assert plant_config_from_dict({"kind": "twin", "seed": 2}) == TwinConfig(seed=2)
    assert isinstance(build_plant(TwinConfig()), MujocoTwin)


def test_every_form_of_plant_choice_gives_the_same_config(tmp_path):
    path = tmp_path / "twin.json"
    path.write_text(json.dumps({"seed": 4}))
    expected = TwinConfig(seed=4)
    for choice in (expected, {"seed": 4}, path, str(path)):
        assert plant_config_from(choice) == expected
        assert twin_config_from(choice) == expected
    assert plant_config_from(None) == TwinConfig()
    assert plant_config_from({"seed": 4}, seed=9) == TwinConfig(seed=9)


def test_a_plant_choice_of_another_type_or_a_bench_for_the_twin_is_refused(tmp_path):
    with pytest.raises(ConfigError, match=r"a plant config is a TwinConfig.*Got int"):
        plant_config_from(3)
    path = tmp_path / "bench.json"
    path.write_text(json.dumps({"kind": "bench"}))
    refusal = re.escape(f"{path}: sweeps need the twin, not a bench config; give a twin")
    with pytest.raises(ConfigError, match=refusal):
        twin_config_from(path, needs="sweeps need the twin")
    with pytest.raises(ConfigError, match="plant config: this command studies the MuJoCo twin, not a bench"):
        twin_config_from(BenchConfig())


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"kind": "robot"}, "kind must be 'twin' or 'bench'"),
        ({"kind": "bench", "rate": 40}, "unknown key(s) ['rate']"),
        ({"kind": "bench", "watchdog_s": 0}, "watchdog_s must be a finite number > 0"),
        ({"kind": "bench", "watchdog_s": True}, "watchdog_s must be a finite number > 0"),
        ({"kind": "bench", "pose_source": "camera"}, "pose_source must be 'topic' or 'ndi'"),
        ({"kind": "bench", "registration": [[1, 0, 0]]}, "registration must be a 4×4 matrix"),
        ({"kind": "bench", "ros": 3}, "ros must be 1 or 2 (the ROS version). Got 3"),
        ({"kind": "bench", "ros": 2.0}, "ros must be 1 or 2 (the ROS version). Got 2.0"),
        ({"kind": "bench", "ros": True}, "ros must be 1 or 2 (the ROS version). Got True"),
        ({"kind": "bench", "ros": 2, "domain_id": 233}, "domain_id must be an integer from 0 to 232"),
        ({"kind": "bench", "ros": 2, "domain_id": -1}, "domain_id must be an integer from 0 to 232"),
        ({"kind": "bench", "domain_id": 5}, "domain_id is ROS 2's; a ROS 1 bench (ros: 1) has a master_uri"),
        (
            {"kind": "bench", "ros": 2, "master_uri": "http://127.0.0.1:11311"},
            "master_uri is ROS 1's; a ROS 2 bench (ros: 2) has a domain_id",
        ),
    ],
)
def test_bad_plant_configs_are_refused_naming_the_field(data, message):
    with pytest.raises(ConfigError) as error:
        plant_config_from_dict(data, source="cfg.json")
    assert message in str(error.value)


def test_topic_names_sit_under_the_namespace():
    assert topic_names("/lab/") == {
        "command": "/lab/command",
        "tendon_state": "/lab/tendon_state",
        "tip_pose": "/lab/tip_pose",
        "reset_tension": "/lab/reset_tension",
    }


def frame(tracking, quality=0.2, number=5.0):
    """One ``get_frame()`` result for one tool, in the documented layout."""
    return ([10], [1.0e9], [number], [np.asarray(tracking, dtype=float)], [quality])


def test_a_4x4_frame_gives_the_registered_translation():
    matrix = np.eye(4)
    matrix[:3, 3] = [1.0, 2.0, -190.0]
    shift = BenchConfig(registration=((1, 0, 0, 5), (0, 1, 0, 0), (0, 0, 1, 10), (0, 0, 0, 1)))
    np.testing.assert_array_equal(
        frame_position_mm(frame(matrix), 0, registration_matrix(shift)), [6.0, 2.0, -180.0]
    )


def test_a_quaternion_frame_gives_its_last_three_columns():
    row = [[1.0, 0.0, 0.0, 0.0, 3.0, -4.0, -195.0]]
    np.testing.assert_array_equal(frame_position_mm(frame(row), 0, np.eye(4)), [3.0, -4.0, -195.0])


def test_missing_or_poor_samples_are_invalid_never_positions():
    missing = np.full((4, 4), np.nan)
    assert frame_position_mm(frame(missing, quality=np.nan), 0, np.eye(4)) is None
    poor = np.eye(4)
    assert frame_position_mm(frame(poor, quality=1.5), 0, np.eye(4), max_error_mm=1.0) is None
    assert frame_position_mm(frame(poor, quality=0.5), 0, np.eye(4), max_error_mm=1.0) is not None


def test_the_libraries_dummy_tracker_reads_invalid_then_falls_silent(tmp_path):
    rom = tmp_path / "tool.rom"
    rom.write_bytes(b"")
    tracker = NDITracker({"tracker type": "dummy", "romfiles": [str(rom)]})
    source = NdiPoseSource(tracker, BenchConfig(pose_source="ndi"), poll_s=0.001)
    _, skipped, position = source.next_sample(timeout_s=1.0)
    assert position is None and skipped == 0  # the dummy reports NaN: an invalid reading
    with pytest.raises(BenchTimeoutError, match=r"no new frame for 0\.05 s"):
        source.next_sample(timeout_s=0.05)  # its frame number never advances: a silent tracker
    source.close()


def test_frame_counter_gaps_count_as_skipped_samples():
    frames = iter([frame(np.eye(4), number=n) for n in (7.0, 8.0, 11.0)])

    class Replay:
        def get_frame(self):
            return next(frames)

    source = NdiPoseSource(Replay(), BenchConfig(), poll_s=0.0)
    assert [source.next_sample(1.0)[1] for _ in range(3)] == [0, 0, 2]


def test_the_pipeline_refuses_parallel_trials_on_a_bench_before_it_starts(tmp_path, capsys):
    from tdcr.cli import main

    config = tmp_path / "bench.json"
    config.write_text(json.dumps({"kind": "bench"}))
    args = ["pipeline", "--config", str(config), "--executor", "ray", "--out", str(tmp_path / "run")]
    assert main(args) == 2
    assert "a bench is one robot" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_serve_twin_refuses_a_bench_config(tmp_path, capsys):
    from tdcr.cli import main

    config = tmp_path / "bench.json"
    config.write_text(json.dumps({"kind": "bench"}))
    assert main(["bench", "serve-twin", "--config", str(config)]) == 2
    assert "serve-twin needs a twin config, not a bench config" in capsys.readouterr().err


@pytest.mark.parametrize("command", [["plant", "info"], ["plant", "export"], ["plant", "characterise"]])
def test_commands_that_study_the_twin_refuse_a_bench_config(tmp_path, capsys, command):
    from tdcr.cli import main

    config = tmp_path / "bench.json"
    config.write_text(json.dumps({"kind": "bench"}))
    out = tmp_path / "out"
    assert (
        main([*command, "--config", str(config), *(["--out", str(out)] if command[1] != "info" else [])]) == 2
    )
    assert "this command studies the MuJoCo twin" in capsys.readouterr().err
    assert not out.exists()


def test_the_bench_config_says_which_motor_drives_which_tendons():
    """The default is the thesis's endoscope ([A, B, -B, -A] on the wire); a two-section
    bench lists four pairs and eight tendons, and each motor's command pulls its first
    tendon by +u and releases the second by u; a tendon in no pair, or in two, is refused."""
    endoscope = BenchConfig()
    np.testing.assert_array_equal(
        endoscope.tendon_displacements(np.array([2.0, -3.0])), [2.0, -3.0, 3.0, -2.0]
    )
    assert endoscope.channels == endoscope_channels()
    tendons = ("A1", "B1", "C1", "D1", "A2", "B2", "C2", "D2")
    pairs = (("A1", "D1"), ("B1", "C1"), ("A2", "D2"), ("B2", "C2"))
    two = BenchConfig.from_dict(
        {"kind": "bench", "tendons": list(tendons), "pairs": [list(p) for p in pairs]}
    )
    assert two.channels.command_names == ("A1", "B1", "A2", "B2") and two.channels.n_tendons == 8
    np.testing.assert_array_equal(
        two.tendon_displacements(np.array([1.0, 2.0, 3.0, 4.0])), [1.0, 2.0, -2.0, -1.0, 3.0, 4.0, -4.0, -3.0]
    )
    with pytest.raises(ConfigError, match="each tendon in exactly one pair"):
        BenchConfig(tendons=tendons, pairs=pairs[:3])
    with pytest.raises(ConfigError, match="each tendon in exactly one pair"):
        BenchConfig(pairs=(("A", "D"), ("A", "C")))


def test_serve_twin_speaks_the_pairs_of_the_twin_it_serves():
    """Each motor of a twin pulls the tendon it is named after against the thesis's
    antagonist (A against D, B against C) of its section."""
    from tdcr.plant import twin_channels
    from tdcr.plant.bench_twin import twin_bench_config

    assert twin_bench_config(twin_channels(TwinConfig())).pairs == (("A", "D"), ("B", "C"))
    two = twin_bench_config(twin_channels(TwinConfig.load(TWO_SECTIONS)))
    assert two.pairs == (("A1", "D1"), ("B1", "C1"), ("A2", "D2"), ("B2", "C2"))
    assert two.tendons == ("A1", "B1", "C1", "D1", "A2", "B2", "C2", "D2")


def test_the_identification_length_study_refuses_parallel_cells_on_a_bench(tmp_path, capsys):
    """A bench is one robot: the study's cells would drive it at once on Ray, so that is
    refused before anything is written (on the local executor they run one after another)."""
    from tdcr.cli import main

    config = tmp_path / "bench.json"
    config.write_text(json.dumps({"kind": "bench"}))
    args = ["study", "identification-length", "--config", str(config), "--executor", "ray"]
    assert main([*args, "--out", str(tmp_path / "lengths")]) == 2
    assert "a bench is one robot" in capsys.readouterr().err
    assert not (tmp_path / "lengths").exists()
