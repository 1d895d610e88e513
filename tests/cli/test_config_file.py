"""`jaxlift solve --config FILE.toml`: the [problem] table of a config (or grid) file, its one-line
errors, its agreement with --warm-start, and one small solve that reports the configuration."""

import contextlib
import dataclasses
import io
import json
import subprocess
import sys
import tomllib
from types import SimpleNamespace

import jax
import pytest
from conftest import CACHE
from fake_lifts import fake_result
from tiny_build import TINY

from jaxlift import cli
from jaxlift.cli.solve import solve_config
from jaxlift.database import LiftDB, write_lifts
from jaxlift.errors import JaxliftError
from jaxlift.grid import describe_config, grid_from_dict, load_problem_config, problem_config_from_table
from jaxlift.objectives import objective
from jaxlift.problem import ProblemConfig
from jaxlift.task import paper_task

SMALL = ProblemConfig(n_ctrl=6, n_time=5)


def test_problem_table_to_config():
    table = {"n_ctrl": 7, "n_time": 9, "normalize_torques": True, "robot_weight": 0.5, "box_tilt": 0.2}
    assert problem_config_from_table(table) == ProblemConfig(
        n_ctrl=7, n_time=9, normalize_torques=True, robot_weight=0.5, box_tilt=0.2
    )
    assert problem_config_from_table({}) == ProblemConfig()
    # every field of ProblemConfig is a key, whatever fields it has
    every = {f.name: getattr(SMALL, f.name) for f in dataclasses.fields(ProblemConfig)}
    assert problem_config_from_table(every) == SMALL
    # the grid loader reads its [problem] with the same function, so the same errors
    with pytest.raises(JaxliftError, match=r"^grid: \[problem\]: n_ctrl must be an integer"):
        grid_from_dict({"problem": {"n_ctrl": 8.5}})


def test_config_file_may_be_a_grid_file(tmp_path):
    path = tmp_path / "small.toml"
    path.write_text("[problem]\nn_ctrl = 6\nn_time = 5\nhuman_couple_limit = 4.0\n")
    assert load_problem_config(path) == ProblemConfig(n_ctrl=6, n_time=5, human_couple_limit=4.0)
    grid = tmp_path / "grid.toml"
    text = "[problem]\nn_ctrl = 6\nn_time = 5\n" + TINY  # [problem] and [axes]: only [problem] is used
    grid.write_text(text)
    assert load_problem_config(grid) == SMALL == grid_from_dict(tomllib.loads(text)).config


def test_describe_config_names_what_is_not_the_default():
    assert describe_config(ProblemConfig()) == "n_ctrl=9, n_time=13"
    config = ProblemConfig(n_ctrl=6, n_time=5, normalize_torques=False, robot_weight=0.5)
    assert describe_config(config) == "n_ctrl=6, n_time=5, normalize_torques=false, robot_weight=0.5"


BAD = [
    (None, "config file {path} does not exist"),
    ("[problem\nn_ctrl = 6\n", "config file {path} is not valid TOML"),
    ("[problem]\nn_knots = 4\n", "config file {path}: unknown [problem] keys n_knots; known: "),
    ('[problem]\nn_ctrl = "8"\n', "config file {path}: [problem]: n_ctrl must be an integer, got '8'"),
    ("[problem]\nn_ctrl = 8.5\n", "n_ctrl must be an integer, got 8.5"),
    ("[problem]\nn_ctrl = 5\n", "n_ctrl must be at least 6"),
    ("[problem]\nn_time = 2\n", "n_time must be at least 3"),
    ("[problem]\nhuman_couple_limit = -1.0\n", "human_couple_limit must be positive, got -1.0"),
    ("[problem]\nbox_tilt = nan\n", "box_tilt must be a finite number, got nan"),
    ("[problem]\nnormalize_torques = 1\n", "normalize_torques must be true or false, got 1"),
    ("[problem]\nspeed_limits = 1\n", "speed_limits must be true or false, got 1"),
    ("[problem]\ntorque_margin = 1.0\n", "torque_margin must be a number in [0, 1), got 1.0"),
    ("[problem]\ntorque_margin = false\n", "torque_margin must be a number in [0, 1), got False"),
    ("problem = 3\n", "config file {path}: [problem] must be a table"),
    ("n_ctrl = 6\n", "keys n_ctrl are outside any table; put them under [problem]"),
    ("[task]\nbox_mass = 5.0\n", "config file {path} has no [problem] table"),
    ("[problem]\nn_ctrl = 6\n[solver]\ntol = 1\n", "unknown tables solver; known: problem, task, axes"),
]


@pytest.mark.parametrize("text, message", BAD)
def test_bad_config_files_are_one_line_and_exit_2(tmp_path, capsys, text, message):
    """In-process (the CLI's main); the subprocess test below checks one case from outside."""
    path, out = tmp_path / "config.toml", tmp_path / "lift.h5"
    if text is not None:
        path.write_text(text)
    assert cli.main(["solve", "--config", str(path), "--out", str(out), "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("\n") == 1
    assert captured.err.startswith("jaxlift: error: ") and message.format(path=path) in captured.err
    assert not out.exists()


def test_bad_config_file_from_the_command_line(tmp_path):
    path, out = tmp_path / "config.toml", tmp_path / "lift.h5"
    path.write_text('[problem]\nn_ctrl = "8"\n')
    run = subprocess.run(
        [sys.executable, "-m", "jaxlift.cli", "solve", "--config", str(path), "--out", str(out)],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 2 and "Traceback" not in run.stderr
    message = f"config file {path}: [problem]: n_ctrl must be an integer, got '8'"
    assert run.stderr == f"jaxlift: error: {message}\n"
    assert not out.exists()


def test_config_must_agree_with_the_warm_start_database(tmp_path, capsys):
    db_path = write_lifts(tmp_path / "lifts.h5", [fake_result(paper_task(), 1, SMALL)])
    db = LiftDB(db_path)
    same, other = tmp_path / "same.toml", tmp_path / "other.toml"
    same.write_text("[problem]\nn_ctrl = 6\nn_time = 5\n")
    other.write_text("[problem]\nn_ctrl = 6\nn_time = 7\n")

    def args(config, objective=None):
        return SimpleNamespace(config=config and str(config), warm_start=str(db_path), objective=objective)

    assert solve_config(args(same), db) == SMALL
    assert solve_config(args(None), db) == SMALL
    assert solve_config(args(same, objective="human_robot"), db) == SMALL  # the database's objective
    mismatch = f"^--config {same} with --objective strength .* is not the configuration"
    with pytest.raises(JaxliftError, match=mismatch):
        solve_config(args(same, objective="strength"), db)
    out = tmp_path / "lift.h5"
    argv = ["solve", "--config", str(other), "--warm-start", str(db_path), "--out", str(out)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and not out.exists()
    assert (
        f"--config {other} (n_ctrl=6, n_time=7) is not the configuration of --warm-start {db_path} "
        "(n_ctrl=6, n_time=5)" in err
    )


def test_solve_with_a_config_file_reports_it(tmp_path):
    """One small solve (n_ctrl 6, n_time 5 under the paper's objective, one start: the
    continuation tests' program, in the tests' compile cache) in JSON, then the text summary of
    the same solve (compiled by then).  So coarse a configuration leaves the grasp between time
    points: the solver converges and the lift is stored as uncertified (exit 1), its certificate
    in the summary."""
    path, out = tmp_path / "small.toml", tmp_path / "lift.h5"
    path.write_text("[problem]\nn_ctrl = 6\nn_time = 5\nnormalize_torques = false\nrobot_weight = 0.0\n")
    small = objective("paper").applied_to(SMALL)
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        assert cli.main(["solve", "--config", str(path), "--single-start", "--json", "--out", str(out)]) == 1
    summary = json.loads(stdout.getvalue())
    assert summary["config"] == dataclasses.asdict(small) and summary["config_file"] == str(path)
    assert summary["status"] == "uncertified" and summary["certificate_failures"]
    assert summary["certificate"]["samples"] == 81
    assert LiftDB(out).config == small and summary["n_variables"] == len(LiftDB(out).lift(0).x)
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        assert cli.main(["solve", "--config", str(path), "--single-start"]) == 1
    shown = "n_ctrl=6, n_time=5, normalize_torques=false, robot_weight=0"
    assert f"configuration (from {path}): {shown}\n" in stdout.getvalue()
    # the CLI's set-up (jaxlift.runtime.ensure) found the process set up and kept the tests' cache
    assert jax.config.jax_compilation_cache_dir == str(CACHE)
