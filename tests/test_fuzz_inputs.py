"""Every file kind a command reads, damaged every way its container allows, through every
command that reads it: exit 2, one line that names the file, nothing left behind, nothing run.

The table (:data:`KINDS`) is the docs' list of what is checked (``docs/bad-input.md``). A
kind is a valid file made once per session, the mutations its container can carry
(:mod:`fuzzing`) and the commands that read it. Each case copies the valid inputs into its own
folder, damages one file, runs the command in-process and checks:

* exit status 2 and one line on stderr, ``error: `` + the damaged file's name;
* the case's folder byte-identical afterwards, apart from nothing: no output folder, no file
  beside the input, an existing run folder unchanged (a resume that is refused);
* the pickle payload's marker file never created.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from conftest import CHECKPOINTED_RUN, LOCAL_GOAL, write_finished_cells, write_recording
from fuzzing import (
    BYTE_MUTATIONS,
    CSV_MUTATIONS,
    MUTATIONS,
    ByteKind,
    CsvKind,
    JsonKind,
    Mutator,
    NpzKind,
    ParquetKind,
    TorchKind,
)

from tdcr.cli import main
from tdcr.envs import LocalTask, NarxBackend, ReachEnv
from tdcr.experiments.length_cells import MPC_FIGURES, LengthStudyConfig
from tdcr.experts.trajectories import ExpertConfig, generate_experts
from tdcr.policies.demonstrations import Demonstrations
from tdcr.policies.policy_file import save_actor_of
from tdcr.sac.config import SacConfig
from tdcr.sac.learner import TdcrSAC
from tdcr.sysid.synthetic import linear_narx

GOAL = LOCAL_GOAL
CHECKPOINT_RUN = [*CHECKPOINTED_RUN, *GOAL]


def run_cli(args: list[str]) -> int:
    return main([str(a) for a in args])


# --- valid files, made once ----------------------------------------------------------------
@dataclass(frozen=True)
class Valid:
    """The valid files of the suite (in ``folder``); the case copies what it needs."""

    folder: Path

    def __truediv__(self, name: str) -> Path:
        return self.folder / name


def make_valid_files(folder: Path) -> None:
    model = linear_narx()
    model.save(folder / "model.npz")
    write_recording(folder / "run.parquet")
    write_recording(folder / "repaired.parquet", repaired_rows=range(20, 25))
    experts = ExpertConfig(grid=2, horizon=5, per_pair=1, max_iterations=2)
    generate_experts(model, experts).save(folder / "experts.npz")
    env = ReachEnv(NarxBackend(model), LocalTask(np.array([35.0, -17.5, -180.0])))
    save_actor_of(TdcrSAC("MlpPolicy", env, **SacConfig().sb3_kwargs()), folder / "policy.pt")
    count = 20
    rng = np.random.default_rng(0)
    observations = rng.uniform(-1, 1, (count, 90)).astype(np.float32)
    Demonstrations(
        np.zeros(count, dtype=np.int32),
        np.arange(count, dtype=np.int32),
        observations,
        rng.uniform(-1, 1, (count, 2)).astype(np.float32),
        rng.uniform(-1, 0, count).astype(np.float32),
        observations,
        np.zeros(count, dtype=bool),
        np.tile([35.0, -17.5, -180.0], (count, 1)),
    ).to_parquet(folder / "demos.parquet", {})
    samples = np.random.default_rng(1).uniform(-1, 1, (21, 2))
    rows = "".join(f"{k * 0.025:.3f},{u:.6f},{y:.6f}\n" for k, (u, y) in enumerate(samples))
    (folder / "table.csv").write_text("t,u,y\n" + rows)
    twin = {"youngs_modulus_pa": 2.0e6, "tip_load_n": [0.0, 0.0, 0.0], "tracker": {"position_noise_mm": 0.1}}
    write_json(folder / "twin.json", twin)
    write_json(
        folder / "bench.json",
        {
            "kind": "bench",
            "rate_hz": 40.0,
            "workspace_mm": {"x": [-40, 40], "y": [-40, 40], "z": [-200, -150]},
        },
    )
    write_json(
        folder / "bench_ros2.json",
        {
            "kind": "bench",
            "ros": 2,
            "domain_id": 7,
            "workspace_mm": {"x": [-40, 40], "y": [-40, 40], "z": [-200, -150]},
        },
    )
    write_json(folder / "guide.json", {"guide": "residual"})
    write_json(folder / "sac.json", {"learning_rate": 3e-4, "buffer_size": 300, "batch_size": 16})
    write_json(
        folder / "warm.json", {"prior_data": [str(folder / "demos.parquet")], "prior_regularisation": 0.1}
    )
    write_json(
        folder / "arms.json", {"policy": {"init": [str(folder / "policy.pt")], "sac": {"gamma": 0.99}}}
    )
    assert run_cli(["mpc", "export", "--model", folder / "model.npz", "--out", folder / "mpc"]) == 0
    (folder / "mpc" / "mpc_controller.json").rename(folder / "controller.json")
    train = ["train", "--model", folder / "model.npz", "--sac-config", folder / "sac.json", *CHECKPOINT_RUN]
    assert run_cli([*train, "--out", folder / "run"]) == 0
    study = ["study", "local", "--episodes", "1", "--evaluations", "2", "--workers", "1"]
    assert run_cli([*study, "--out", folder / "study"]) == 0
    lengths = LengthStudyConfig(lengths=(500,), excitations=("square",), seeds=1)
    write_finished_cells(folder / "lengths", lengths, lambda cell: dict.fromkeys(MPC_FIGURES, 1.0))
    stage = {"fingerprint": "0" * 16, "seconds": 1.0, "finished": 1.0}
    (folder / "pipeline").mkdir()
    write_json(folder / "pipeline" / "pipeline.json", {"profile": "quick", "stages": {"plant": stage}})


def write_json(path: Path, payload: dict) -> None:
    path.write_text(json.dumps(payload))


@pytest.fixture(scope="session")
def valid(tmp_path_factory) -> Valid:
    folder = tmp_path_factory.mktemp("valid")
    make_valid_files(folder)
    return Valid(folder)


# --- the table -----------------------------------------------------------------------------
Reader = Callable[[Valid, Path, Path], list]
"""(valid files, the damaged file, the case's output folder) → the command's arguments."""


@dataclass(frozen=True)
class Kind:
    """A file kind: its valid file (``source``, relative to the valid folder), how to damage
    it, the mutations its container carries and the commands that read it. ``copies``: the
    valid folders a case needs around the damaged file (a run to resume, a study to rerun;
    ``source`` is then a file inside one of them)."""

    source: str
    mutator: Mutator
    readers: dict[str, Reader]
    mutations: tuple[str, ...]
    copies: tuple[str, ...] = ()


def command(*head: object) -> Reader:
    """A reader running ``head`` with the damaged file where ``BAD`` stands, the valid file
    ``name`` where ``VALID / name`` stands, and ``--out`` the case's output folder."""

    def args(valid: Valid, bad: Path, out: Path) -> list:
        resolved = [bad if a is BAD else valid / a.name if isinstance(a, ValidFile) else a for a in head]
        return [*resolved, "--out", out]

    return args


@dataclass(frozen=True)
class ValidFile:
    name: str


BAD = object()
"""Where the damaged file goes in a :func:`command`."""
MODEL, EXPERTS, POLICY, RUN = (
    ValidFile("model.npz"),
    ValidFile("experts.npz"),
    ValidFile("policy.pt"),
    ValidFile("run.parquet"),
)
GUIDED = ("--warm-start", ValidFile("guide.json"), "--guide", BAD)
TRAIN_ON_MODEL = ("train", "--steps", "50", "--evaluations", "2", *GOAL, "--model", MODEL)
STUDY = ("study", "local", "--episodes", "1", "--evaluations", "2", "--workers", "1")
LENGTH_STUDY = (
    "study",
    "identification-length",
    "--lengths",
    "500",
    "--excitations",
    "square",
    "--seeds",
    "1",
)


def recording_readers(raw: bool) -> dict[str, Reader]:
    """The commands that read a recording (a raw one is also repaired)."""
    readers = {
        "sysid analyze": command("sysid", "analyze", BAD, "--max-lag", "5"),
        "sysid identify": lambda v, bad, out: [
            *("sysid", "identify", bad, "--delays", "2", "--hidden", "3", "--br-epochs", "1"),
            *("--lm-epochs", "0", "--out", out / "model.npz"),
        ],
        "sysid validate": command("sysid", "validate", MODEL, BAD),
        "plant calibrate": command("plant", "calibrate", BAD),
    }
    if raw:
        readers["sysid repair"] = lambda v, bad, out: ["sysid", "repair", bad, "--out", out / "r.parquet"]
    return readers


def config_readers(names: tuple[str, ...] | None = None) -> dict[str, Reader]:
    """The commands that take ``--config`` (with the options that make them read it)."""
    readers = {
        "plant info": lambda v, bad, out: ["plant", "info", "--config", bad],
        "plant sweep": command("plant", "sweep", "--config", BAD),
        "plant characterise": command("plant", "characterise", "--config", BAD),
        "plant calibrate": command("plant", "calibrate", RUN, "--config", BAD),
        "sysid collect": command(
            *("sysid", "collect", "--config", BAD, "--samples", "60", "--validation-samples", "60"),
            *("--step-samples", "80"),
        ),
        "train": command(*TRAIN_ON_MODEL, "--backend", "plant", "--config", BAD),
        "evaluate": command("evaluate", POLICY, "--backend", "plant", "--config", BAD, *GOAL),
        "robustness": command(
            "robustness",
            "--model",
            MODEL,
            "--experts",
            EXPERTS,
            "--policy",
            POLICY,
            "--repeats",
            "1",
            "--config",
            BAD,
        ),
        "mpc evaluate": command("mpc", "evaluate", "--model", MODEL, "--backend", "plant", "--config", BAD),
        "study": command(*STUDY, "--config", BAD),
        "study identification-length": command(*LENGTH_STUDY, "--config", BAD),
        "pipeline": command("pipeline", "--config", BAD),
    }
    return {name: readers[name] for name in names or readers}


def warm_started_train(v: Valid, bad: Path, out: Path) -> list:
    """``train`` with a warm start (beside ``bad``) whose prior data is ``bad``."""
    return [*command(*TRAIN_ON_MODEL)(v, bad, out), "--warm-start", bad.parent / "warm.json"]


def resume(v: Valid, bad: Path, out: Path) -> list:
    """``train --resume`` of the run copied beside ``out``."""
    train = ["train", "--model", v / "model.npz", "--sac-config", v / "sac.json", *CHECKPOINT_RUN]
    return [*train, "--out", out.parent / "run", "--resume"]


def study_rerun(v: Valid, bad: Path, out: Path) -> list:
    """The study copied beside ``out``, run again."""
    return [*STUDY, "--out", out.parent / "study"]


CELL = "lengths/cells/square-500-seed0"


def length_study_rerun(v: Valid, bad: Path, out: Path) -> list:
    """The identification-length study copied beside ``out``, run again."""
    return [*LENGTH_STUDY, "--out", out.parent / "lengths"]


def with_rows(table: pa.Table, count: int) -> pa.Table:
    return table.slice(0, count)


def resized_observations(table: pa.Table) -> pa.Table:
    """Demonstrations whose observations have 89 values, not the env's 90."""
    column = table.column("observation").combine_chunks()
    values = column.values.to_numpy().reshape(len(column), -1)[:, :-1].ravel()
    index = table.column_names.index("observation")
    return table.set_column(index, "observation", pa.FixedSizeListArray.from_arrays(pa.array(values), 89))


def json_kind(
    source: str, mutator: JsonKind, readers: dict[str, Reader], copies: tuple[str, ...] = ()
) -> Kind:
    return Kind(source, mutator, readers, mutator.mutations(), copies)


def checkpoint_file(name: str) -> Kind:
    return Kind(f"run/checkpoint/{name}", ByteKind(), {"train --resume": resume}, BYTE_MUTATIONS, ("run",))


TRIAL = "study/trials/random-seed0"
KINDS: dict[str, Kind] = {
    "recording (Parquet)": Kind(
        "run.parquet",
        ParquetKind("tension_B_n", "command_A_mm", b"tdcr", lambda t: with_rows(t, 0)),
        recording_readers(raw=True),
        MUTATIONS,
    ),
    "repaired recording (Parquet)": Kind(
        "repaired.parquet",
        ParquetKind("x_mm", "repaired", b"tdcr", lambda t: with_rows(t, 0)),
        recording_readers(raw=False),
        MUTATIONS,
    ),
    "CSV table (sysid import)": Kind(
        "table.csv",
        CsvKind("u", "y"),
        {
            "sysid import": lambda v, bad, out: [
                *("sysid", "import", bad, "--out", out / "run.parquet", "--time", "t"),
                *("--command", "u:V", "--output", "y:rad"),
            ]
        },
        CSV_MUTATIONS,
    ),
    "model.npz": Kind(
        "model.npz",
        NpzKind("b1", "w2"),
        {
            "sysid validate": command("sysid", "validate", BAD, RUN),
            "plant calibrate": command("plant", "calibrate", RUN, "--validation", RUN, "--model", BAD),
            "experts": command("experts", "--model", BAD, "--grid", "2"),
            "clone": command("clone", "--model", BAD, "--experts", EXPERTS, "--no-plant"),
            "train": command(*TRAIN_ON_MODEL[:-1], BAD),
            "evaluate": command("evaluate", POLICY, "--model", BAD, *GOAL),
            "robustness": command("robustness", "--model", BAD, "--experts", EXPERTS, "--policy", POLICY),
            "mpc export": command("mpc", "export", "--model", BAD),
            "mpc evaluate": command("mpc", "evaluate", "--model", BAD),
            "mpc dagger": command("mpc", "dagger", "--model", BAD, "--no-plant"),
        },
        MUTATIONS,
    ),
    "experts.npz": Kind(
        "experts.npz",
        NpzKind("inputs_mm", "goal"),
        {
            "clone": command("clone", "--model", MODEL, "--experts", BAD, "--no-plant"),
            "robustness": command("robustness", "--model", MODEL, "--experts", BAD, "--policy", POLICY),
        },
        MUTATIONS,
    ),
    "policy (.pt)": Kind(
        "policy.pt",
        TorchKind("mu.weight", "observation_size", "net_arch"),
        {
            "evaluate": command("evaluate", BAD, "--model", MODEL, *GOAL),
            "train --init": command(*TRAIN_ON_MODEL, "--init", BAD),
            "train --guide": command(*TRAIN_ON_MODEL, *GUIDED),
            "robustness": command("robustness", "--model", MODEL, "--experts", EXPERTS, "--policy", BAD),
            "study --init": lambda v, bad, out: [*STUDY, "--init", f"policy={bad}", "--out", out],
        },
        MUTATIONS,
    ),
    "controller (JSON)": json_kind(
        "controller.json",
        JsonKind(("config", "move_weight"), ("config", "tracking_weights"), ("model_sha256",)),
        {
            "evaluate": command("evaluate", BAD, "--model", MODEL, *GOAL),
            "train --guide": command(*TRAIN_ON_MODEL, *GUIDED),
        },
    ),
    "demonstrations (Parquet)": Kind(
        "demos.parquet",
        ParquetKind("reward", "action", b"tdcr", resized_observations),
        {"train --warm-start prior_data": warm_started_train},
        MUTATIONS,
    ),
    "twin config (JSON)": json_kind(
        "twin.json", JsonKind(("youngs_modulus_pa",), ("tip_load_n",)), config_readers()
    ),
    "bench config (JSON)": json_kind(
        "bench.json",
        JsonKind(("rate_hz",), ("workspace_mm", "x"), ("kind",)),
        config_readers(("sysid collect", "train", "study", "pipeline")),
    ),
    "bench config over ROS 2 (JSON)": json_kind(
        "bench_ros2.json",
        JsonKind(("ros",), ("workspace_mm", "x"), ("kind",)),
        config_readers(("sysid collect", "train")),
    ),
    "SAC config (JSON)": json_kind(
        "sac.json", JsonKind(("learning_rate",)), {"train": command(*TRAIN_ON_MODEL, "--sac-config", BAD)}
    ),
    "warm-start config (JSON)": json_kind(
        "warm.json",
        JsonKind(("prior_regularisation",)),
        {"train": command(*TRAIN_ON_MODEL, "--warm-start", BAD)},
    ),
    "study arms (JSON)": json_kind(
        "arms.json", JsonKind(("policy", "sac", "gamma")), {"study --arms": command(*STUDY, "--arms", BAD)}
    ),
    "run.json (train --resume)": json_kind(
        "run/run.json",
        JsonKind(("total_steps",), ("schedule",), ("spec",)),
        {"train --resume": resume},
        ("run",),
    ),
    **{
        f"checkpoint {name}": checkpoint_file(name)
        for name in ("model.zip", "model_state.npz", "replay_buffer.npz", "rng.pt", "environment.npz")
    },
    "checkpoint state.json": json_kind(
        "run/checkpoint/state.json",
        JsonKind(("num_timesteps",), None, ("files",)),
        {"train --resume": resume},
        ("run",),
    ),
    "trial_spec.json (study rerun)": json_kind(
        f"{TRIAL}/trial_spec.json",
        JsonKind(("trial", "steps"), None, ("trial",)),
        {"study": study_rerun},
        ("study",),
    ),
    "trial.json (study rerun)": json_kind(
        f"{TRIAL}/trial.json",
        JsonKind(("evaluations", 0, "score_mm"), None, ("evaluations",)),
        {"study": study_rerun},
        ("study",),
    ),
    "study.json (identification-length --learning)": json_kind(
        "study/study.json",
        JsonKind(("curves", "random", "scores_mm", 0, 0), ("curves", "random", "steps"), ("curves",)),
        {"study identification-length": lambda v, bad, out: [*LENGTH_STUDY, "--learning", bad, "--out", out]},
        ("study",),
    ),
    "cell_spec.json (identification-length rerun)": json_kind(
        f"{CELL}/cell_spec.json",
        JsonKind(("validation_samples",), None, ("twin",)),
        {"study identification-length": length_study_rerun},
        ("lengths",),
    ),
    "cell.json (identification-length rerun)": json_kind(
        f"{CELL}/cell.json",
        JsonKind(("mpc", "local_steady_state_error_mm"), None, ("mpc",)),
        {"study identification-length": length_study_rerun},
        ("lengths",),
    ),
    "pipeline.json (pipeline rerun)": json_kind(
        "pipeline/pipeline.json",
        JsonKind(("stages", "plant", "seconds"), None, ("stages",)),
        {"pipeline": lambda v, bad, out: ["pipeline", "--out", bad.parent]},
        ("pipeline",),
    ),
}
CASES = [
    pytest.param(name, mutation, reader, id=f"{name}-{mutation}-{reader}")
    for name, kind in KINDS.items()
    for mutation in kind.mutations
    for reader in kind.readers
]


def tree(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` and its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize(("name", "mutation", "reader"), CASES)
def test_a_damaged_input_is_refused_in_one_line_and_leaves_nothing(
    valid, tmp_path, capsys, name, mutation, reader
):
    kind = KINDS[name]
    for folder in kind.copies:
        shutil.copytree(valid / folder, tmp_path / folder)
    bad = tmp_path / (kind.source if kind.copies else Path(kind.source).name)
    marker = tmp_path / "payload-ran"
    bad.write_bytes(kind.mutator.mutate(valid / kind.source, mutation, marker))
    if name == "demonstrations (Parquet)":  # the warm start that names it
        write_json(tmp_path / "warm.json", {"prior_data": [str(bad)]})
    args = kind.readers[reader](valid, bad, tmp_path / "out")
    before = tree(tmp_path)
    code = run_cli(args)
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert err.startswith("error: ") and "\n" not in err and "\r" not in err, err
    assert bad.name in err, err
    assert tree(tmp_path) == before, "the command left output behind"
    assert not marker.exists(), "a pickle in the file ran"


def test_the_docs_list_what_the_suite_checks():
    """The docs' table of checked inputs (``docs/bad-input.md``) is :data:`KINDS`: every kind
    with its commands."""
    page = (Path(__file__).resolve().parents[1] / "docs" / "bad-input.md").read_text()
    rows = {
        cells[0]: cells[2]
        for line in page.splitlines()
        if line.startswith("| ") and len(cells := [c.strip() for c in line.strip("|").split("|")]) == 3
    }
    for name, kind in KINDS.items():
        assert name in rows, f"docs/bad-input.md's input table lacks {name}"
        assert rows[name] == ", ".join(f"`{reader}`" for reader in kind.readers), name
