"""The controller × env matrix of ``adaptive-slam train``: every pair of a ``controller/`` option
and an ``env/`` option either runs (a ``debug=smoke`` run that writes its outputs with finite
numbers) or is refused from the config alone, before the env is built, with a message naming what
is missing and which env fits; every ``experiment/`` file runs under ``debug=smoke`` too.

The pairs run in-process (``builders.train``, the function the Hydra app calls), which is faster
than a subprocess per pair; the CLI's exit code for a refused pair is checked once.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterator
from importlib import resources
from pathlib import Path
from typing import Any

import pytest
from adaptive_slam.trainers import builders, schemas
from hydra import compose, initialize_config_module

from adaptive_slam.cli import main
from adaptive_slam.errors import ConfigError

schemas.register_configs()

CONF = resources.files("adaptive_slam.conf")


def options(group: str) -> list[str]:
    folder = CONF.joinpath(group)
    return sorted(p.name[: -len(".yaml")] for p in folder.iterdir() if p.name.endswith(".yaml"))


#: The pairs that run (controller, env).
RUNS = [
    ("static", "race"),
    ("static", "slam2d_params"),
    ("static", "slam2d_keyframe"),
    ("sac", "race"),
    ("sac", "slam2d_params"),
    ("eigen_context", "race"),
    ("eigen_context", "slam2d_params"),
    ("sac_encoder", "race"),  # the race env's IMU window as tokens, [c, parameters] as context
    ("ppo", "race"),  # the Gaussian head: incremental parameter updates, as SAC's action
    ("ppo", "slam2d_keyframe"),  # the Bernoulli keyframe / loop heads
    ("static", "lio_gate"),  # the heuristic pre-filter alone (debug=smoke: a synthetic drive)
    ("ppo", "lio_gate"),  # the multitask heads inside the LIO back-end
]

#: The pairs that are refused, with what the message must say (what is missing, what fits).
REFUSED = {
    ("sac", "slam2d_keyframe"): ["observation", "continuous action", "env=race", "slam2d_params"],
    ("eigen_context", "slam2d_keyframe"): ["observation", "continuous action", "env=race"],
    ("sac_encoder", "slam2d_params"): ["IMU window", "imu", "context", "use env=race"],
    ("sac_encoder", "slam2d_keyframe"): ["continuous action", "binary", "use env=race"],
    ("ppo", "slam2d_params"): ["IMU window", "imu", "env=race or env=slam2d_keyframe"],
    ("sac", "lio_gate"): ["observation", "continuous action", "env=race", "slam2d_params"],
    ("eigen_context", "lio_gate"): ["observation", "continuous action", "env=race"],
    ("sac_encoder", "lio_gate"): ["continuous action", "binary", "use env=race"],
}


@pytest.fixture
def conf() -> Iterator[Any]:
    with initialize_config_module("adaptive_slam.conf", version_base="1.3"):
        yield lambda *overrides: compose("config", overrides=list(overrides))


def test_every_pair_is_classified() -> None:
    # a new controller or env must be added to RUNS or REFUSED (and so to the matrix)
    pairs = {(c, e) for c in options("controller") for e in options("env")}
    assert pairs == set(RUNS) | set(REFUSED) and not set(RUNS) & set(REFUSED)


def _check_outputs(run_dir: Path, summary: dict[str, Any]) -> None:
    saved = json.loads((run_dir / "summary.json").read_text())
    assert saved["steps"] == summary["steps"] > 0
    for key in ("mean_reward", "mean_position_error_m"):
        assert math.isfinite(saved[key]), (key, saved[key])
    with (run_dir / "steps.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == saved["steps"]
    assert all(math.isfinite(float(r["reward"])) for r in rows)
    assert (run_dir / "episodes.csv").is_file()


@pytest.mark.slow
@pytest.mark.parametrize(("controller", "env"), RUNS, ids=[f"{c}-{e}" for c, e in RUNS])
def test_pair_runs(conf: Any, tmp_path: Path, controller: str, env: str) -> None:
    cfg = conf(f"env={env}", f"controller={controller}", "debug=smoke", "logger.plots=false")
    summary = builders.train(cfg, tmp_path, labels={"env": env, "controller": controller})
    _check_outputs(tmp_path, summary)
    if controller != "static":
        assert summary["grad_steps"] > 0


@pytest.mark.parametrize(
    ("controller", "env"), sorted(REFUSED), ids=[f"{c}-{e}" for c, e in sorted(REFUSED)]
)
def test_pair_is_refused_before_work(conf: Any, controller: str, env: str) -> None:
    cfg = conf(f"env={env}", f"controller={controller}", "debug=smoke")
    with pytest.raises(ConfigError) as info:
        builders.validate(cfg)
    message = str(info.value)
    assert message.startswith(f"controller={controller} needs ") and f"env={env}" in message
    for part in REFUSED[(controller, env)]:
        assert part in message, (part, message)


def test_trainer_that_does_not_run_the_controller_is_refused(conf: Any) -> None:
    cfg = conf("env=race", "controller=ppo", "trainer=online")
    with pytest.raises(ConfigError, match=r"controller=ppo runs under trainer=ppo"):
        builders.validate(cfg)


def test_cli_refuses_a_pair_in_one_line(tmp_path: Path, capsys: Any) -> None:
    rc = main(["train", "controller=ppo", "debug=smoke", f"hydra.run.dir={tmp_path}"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1
    assert "controller=ppo needs an IMU window" in err and "env=slam2d_params" in err
    assert not tmp_path.exists() or not any(tmp_path.iterdir())  # nothing written


@pytest.mark.slow
@pytest.mark.parametrize("experiment", options("experiment"))
def test_experiment_runs(conf: Any, tmp_path: Path, experiment: str) -> None:
    cfg = conf(f"experiment={experiment}", "debug=smoke", "logger.plots=false")
    summary = builders.train(cfg, tmp_path, labels={"experiment": experiment})
    _check_outputs(tmp_path, summary)
