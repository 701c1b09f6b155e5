"""The ``adaptive-slam train`` config tree (``conf/config.yaml`` and its groups), its schemas, the
Hydra app and ``adaptive-slam summarize``.

Every option file of every group is composed and instantiated; the schemas refuse a wrong key or
type with a message naming it (at compose time and through the command line); ``debug=smoke``
runs each controller end to end on the 2D environments through ``adaptive-slam train``; a 2-job
sweep is collected by ``summarize``. Each test composes with ``initialize_config_module`` and
writes into its own ``tmp_path``.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import importlib
import inspect
import json
import math
from collections.abc import Iterator
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from adaptive_slam.trainers import builders, schemas
from adaptive_slam.trainers.summarize import format_table, summarize, write_rows
from hydra import compose, initialize_config_module
from hydra.errors import ConfigCompositionException
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import ValidationError

from adaptive_slam.cli import main
from adaptive_slam.envs import ParamAdaptEnv, RewardConfig
from adaptive_slam.envs.keyframe_gate import KeyframeGateEnv, KeyframeRewardConfig
from adaptive_slam.envs.lio_gate import LioGateEnv
from adaptive_slam.errors import ConfigError

schemas.register_configs()

# conf/hydra/launcher/joblib.yaml replaces the plugin's config of the same name on purpose (see
# trainers/hydra_app.py, which silences the same warning for users)
pytestmark = pytest.mark.filterwarnings(
    "ignore:(?s).*is validated against ConfigStore schema with the same name:UserWarning"
)

CONF = resources.files("adaptive_slam.conf")
#: The groups of config.yaml (hydra/launcher is checked separately: it needs Hydra's own node).
GROUPS = (
    "env",
    "controller",
    "encoder",
    "trainer",
    "reward",
    "logger",
    "experiment",
    "debug",
    "debug_controller",
    "debug_env",
)


def options(group: str) -> list[str]:
    """The option names of ``group``: its YAML files in the installed config package."""
    folder = CONF.joinpath(*group.split("/"))
    return sorted(p.name[: -len(".yaml")] for p in folder.iterdir() if p.name.endswith(".yaml"))


def has_module(name: str) -> bool:
    try:
        importlib.import_module(name)
    except ImportError:
        return False
    return True


HAS_RACE = has_module("adaptive_slam.envs.race")
needs_race = pytest.mark.skipif(
    not HAS_RACE, reason="adaptive_slam.envs.race (make_race_env) is not written yet"
)


@pytest.fixture
def conf() -> Iterator[Any]:
    """``compose(overrides)`` of ``config.yaml`` inside ``initialize_config_module``."""
    with initialize_config_module("adaptive_slam.conf", version_base="1.3"):
        yield lambda *overrides, **kw: compose("config", overrides=list(overrides), **kw)


def resolved(cfg: DictConfig) -> dict[str, Any]:
    container = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
    assert isinstance(container, dict)
    return {str(k): v for k, v in container.items()}


# --- every option of every group composes ---------------------------------------------------------
def test_the_tree_has_the_contract_groups() -> None:
    defaults = yaml.safe_load(CONF.joinpath("config.yaml").read_text())["defaults"]
    choices = {k: v for d in defaults if isinstance(d, dict) for k, v in d.items()}
    assert {k: choices[k] for k in ("experiment", "debug")} == {"experiment": None, "debug": None}
    for group in ("env", "controller", "encoder", "trainer", "reward", "logger"):
        assert choices[group] in options(group)
    assert {"slam2d_params", "slam2d_keyframe", "race"} <= set(options("env"))
    assert {"sac", "eigen_context", "static", "ppo"} <= set(options("controller"))
    assert {"racing_sac", "racing_static", "multitask_ppo_2d"} <= set(options("experiment"))
    assert {"joblib", "submitit_slurm", "ray"} <= set(options("hydra/launcher"))


#: Companion choices an option needs to make sense (the rest are config.yaml's defaults).
COMPANIONS = {
    ("env", "slam2d_keyframe"): ["controller=ppo"],
    ("controller", "ppo"): ["env=slam2d_keyframe"],
    ("reward", "keyframe"): ["env=slam2d_keyframe", "controller=ppo"],
    # the LIO gate's drives are generated files; debug=smoke swaps in a synthetic one
    ("env", "lio_gate"): ["controller=ppo", "debug=smoke"],
    ("reward", "lio_gate"): ["env=lio_gate", "controller=ppo", "debug=smoke"],
}


def _option_overrides(group: str, name: str) -> list[str]:
    if group == "debug_controller":  # chosen by config.yaml from ${debug}_${controller}
        controller = name.removeprefix("smoke_")
        return ["debug=smoke", *_option_overrides("controller", controller)]
    if group == "debug_env":  # chosen by config.yaml from ${debug}_${env}
        return _option_overrides("env", name.removeprefix("smoke_"))
    return [*COMPANIONS.get((group, name), []), f"{group}={name}"]


ALL_OPTIONS = [(g, n) for g in GROUPS for n in options(g)]


@pytest.mark.parametrize(("group", "name"), ALL_OPTIONS, ids=[f"{g}={n}" for g, n in ALL_OPTIONS])
def test_every_option_composes(conf: Any, group: str, name: str) -> None:
    cfg = conf(*_option_overrides(group, name))
    schemas.check_keys(cfg)
    values = resolved(cfg)  # every interpolation resolves, no ??? left
    assert "???" not in json.dumps(values)
    if group in ("env", "controller", "encoder", "trainer", "reward", "logger"):
        # the option's node is typed by its schema (keys and types checked at compose time)
        node = cfg[group]
        assert dataclasses.is_dataclass(OmegaConf.get_type(node)), f"{group}={name} has no schema"


@pytest.mark.parametrize("name", [n for n in options("env") if n != "race"])
def test_env_options_instantiate(conf: Any, name: str) -> None:
    cfg = conf(*_option_overrides("env", name), "env.max_steps=5")
    env = builders.make_env(cfg.env)
    expected = {
        "slam2d_params": ParamAdaptEnv,
        "slam2d_keyframe": KeyframeGateEnv,
        "lio_gate": LioGateEnv,
    }[name]
    assert type(env) is expected
    assert env.max_steps == 5
    td = env.reset()
    assert td["done"].shape == (1,) and not bool(td["done"])


def test_env_follows_the_controller_context(conf: Any) -> None:
    for controller, context, obs_dim in (
        ("sac", "constrainability", 11),
        ("eigen_context", "eigenvalues", 11),
    ):
        cfg = conf(f"controller={controller}", "env.max_steps=3")
        env = builders.make_env(cfg.env)
        assert isinstance(env, ParamAdaptEnv) and env.context == context
        # [dx, dy, dθ] + the 3-vector score + the 5 controlled parameters: sizes from the pipeline
        assert env.obs_dim == obs_dim
        score = env.reset()["observation"][3:6].numpy()
        if context == "constrainability":
            assert np.all((score >= 0) & (score <= 1))
        else:  # raw eigenvalues of JᵀJ grow with the number of points: far above 1
            assert score.max() > 10


def test_env_brings_its_reward(conf: Any) -> None:
    by_env = {"slam2d_params": "slam2d", "slam2d_keyframe": "keyframe", "race": "racing"}
    for env, reward in by_env.items():
        cfg = conf(f"env={env}", return_hydra_config=True)
        assert cfg.hydra.runtime.choices.reward == reward
    # a reward on the command line wins over the env's
    cfg = conf("env=race", "reward=slam2d", return_hydra_config=True)
    assert cfg.hydra.runtime.choices.reward == "slam2d"
    assert cfg.env.reward.k_icp == 0.2


@pytest.mark.parametrize("name", options("reward"))
def test_reward_options_instantiate(conf: Any, name: str) -> None:
    cfg = conf(f"reward={name}")
    reward = builders._instantiate(cfg.reward)
    if name == "keyframe":
        assert reward == KeyframeRewardConfig()  # the env's documented defaults
        return
    if name == "lio_gate":
        from adaptive_slam.envs.lio_gate import LIO_REWARD

        assert reward == LIO_REWARD  # the yaml and the env's defaults agree
        return
    assert isinstance(reward, RewardConfig) and reward.time_source == "compute_cost"
    if name == "racing":  # the paper's constants: 0.005·(20 − max(T, 0))
        assert (reward.icp_budget_ms, reward.k_icp, reward.w_res, reward.clip) == (20, 0.005, 1, 1)
        assert reward.cost_to_ms == 1.0  # the 3D front-end's compute cost is in model-ms
    if name == "slam2d":
        assert (reward.icp_budget_ms, reward.k_icp, reward.cost_to_ms) == (0.5, 0.2, 6.5e-4)


def test_slam2d_reward_keeps_the_signal_inside_the_clip(conf: Any) -> None:
    # The calibration's claim: with the default parameters the 2D reward stays mostly below the
    # clip, where the paper's 3D constants clip nearly every step at +1.
    import torch

    totals = {}
    paper = ["reward=racing", "reward.cost_to_ms=6.5e-4", "reward.n_low=50"]  # 2D T, 3D budget
    for name, reward in (("slam2d", ["reward=slam2d"]), ("racing", paper)):
        cfg = conf(*reward, "env.max_steps=40", "env.info_keys=true")
        env = builders.make_env(cfg.env)
        td, values = env.reset(), []
        while True:
            td["action"] = torch.zeros(env.action_spec.shape)
            out = env.step(td)["next"]
            values.append(float(out["info", "total"]))
            if bool(out["done"]):
                break
            td = out
        totals[name] = np.array(values)
    assert np.mean(totals["racing"] > 1.0) > 0.9
    assert np.mean(totals["slam2d"] > 1.0) < 0.2
    assert 0.5 < np.median(totals["slam2d"]) < 1.0


@pytest.mark.parametrize("name", options("controller"))
def test_controller_options_instantiate(conf: Any, name: str) -> None:
    cfg = conf(*_option_overrides("controller", name), "seed=7")
    algorithm = builders.make_algorithm(cfg.controller, seed=7, device="cpu")
    assert cfg.controller.name == name
    from adaptive_slam.trainers.ppo import PpoConfig
    from adaptive_slam.trainers.sac_online import SacConfig
    from adaptive_slam.trainers.static import StaticConfig

    # the static controller is a controller with its own (empty) config, not a missing one
    expected: Any = {"ppo": PpoConfig, "static": StaticConfig}.get(name, SacConfig)
    assert type(algorithm) is expected and algorithm.seed == 7 and algorithm.device == "cpu"
    # the YAML holds the trainers' documented defaults, seed aside (and the encoder's choice)
    differs = {"network": "shared_encoder"} if name == "sac_encoder" else {}
    assert dataclasses.replace(algorithm, seed=0) == expected(**differs)


def test_ppo_sizes_come_from_the_encoder_group(conf: Any) -> None:
    cfg = conf("experiment=multitask_ppo_2d", "encoder.d_model=32", "encoder.n_heads=8")
    algorithm = builders.make_algorithm(cfg.controller, seed=0, device="cpu")
    assert (algorithm.d_model, algorithm.n_heads) == (32, 8)


@pytest.mark.parametrize("name", options("trainer"))
def test_trainer_options_instantiate(conf: Any, name: str) -> None:
    cfg = conf(f"trainer={name}")
    loop = builders._instantiate(cfg.trainer)
    assert isinstance(loop, functools.partial)
    assert loop.func is {"online": builders.run_online, "ppo": builders.run_ppo}[name]
    assert loop.keywords["num_threads"] == 1 and loop.keywords["resume"] is None


def test_encoder_and_logger_instantiate(conf: Any, tmp_path: Path) -> None:
    import torch
    from adaptive_slam.modules import SharedTemporalEncoder
    from adaptive_slam.trainers.run_logger import RunLogger

    cfg = conf()
    encoder = SharedTemporalEncoder(6, 12, **resolved(cfg.encoder))  # input sizes: env specs
    out = encoder(torch.zeros(2, 16, 6), torch.zeros(2, 12))
    assert encoder.d_model == 64 and out.sequence.shape == (2, 17, 64)
    logger = builders.make_logger(cfg.logger, tmp_path / "run")
    assert isinstance(logger, RunLogger) and logger.run_dir == tmp_path / "run" and logger.plots


@pytest.mark.parametrize(
    ("experiment", "env", "controller", "trainer", "reward"),
    [
        ("racing_sac", "race", "sac", "online", "racing"),
        ("racing_static", "race", "static", "online", "racing"),
        ("multitask_ppo_2d", "slam2d_keyframe", "ppo", "ppo", "keyframe"),
    ],
)
def test_experiments_select_the_paper_settings(
    conf: Any, experiment: str, env: str, controller: str, trainer: str, reward: str
) -> None:
    cfg = conf(f"experiment={experiment}", return_hydra_config=True)
    choices = cfg.hydra.runtime.choices
    assert (choices.env, choices.controller, choices.trainer, choices.reward) == (
        env,
        controller,
        trainer,
        reward,
    )
    # a controller on the command line swaps in under the same experiment (the baseline)
    if experiment == "racing_sac":
        cfg = conf(f"experiment={experiment}", "controller=eigen_context")
        assert cfg.env.context.value == "eigenvalues" and cfg.env.reward.icp_budget_ms == 20


@pytest.mark.parametrize("controller", ["sac", "sac_encoder", "eigen_context", "static", "ppo"])
def test_smoke_shrinks_every_controller(conf: Any, controller: str) -> None:
    extra = ["env=slam2d_keyframe"] if controller == "ppo" else []
    full, smoke = (
        conf(f"controller={controller}", *extra),
        conf(f"controller={controller}", *extra, "debug=smoke"),
    )
    assert smoke.env.max_steps == 8 and full.env.max_steps is None
    length = "total_frames" if controller == "ppo" else "total_steps"
    assert smoke.trainer[length] <= 32 < full.trainer[length]
    if controller in ("sac", "sac_encoder", "eigen_context"):
        assert smoke.controller.algorithm.batch_size < smoke.trainer.total_steps
        assert smoke.controller.algorithm.warm_start_steps < smoke.trainer.total_steps


# --- hydra/launcher -------------------------------------------------------------------------------
@pytest.mark.parametrize("name", options("hydra/launcher"))
def test_launchers_compose_without_their_plugins(conf: Any, name: str) -> None:
    cfg = conf(f"hydra/launcher={name}", return_hydra_config=True)
    launcher = cfg.hydra.launcher
    assert launcher._target_.startswith("hydra_plugins.")
    if name == "joblib":
        from hydra_plugins.hydra_joblib_launcher.config import JobLibLauncherConf

        assert launcher.n_jobs == 2
        # every key of the plugin's schema, so the file does not lean on Hydra's name matching
        assert set(launcher) == {f.name for f in dataclasses.fields(JobLibLauncherConf)}
    if name == "submitit_slurm":
        assert launcher._target_.endswith("SlurmLauncher") and launcher.max_num_timeout == 0
    if name == "ray":
        assert set(launcher.ray) == {"init", "remote"}


def test_default_launcher_is_the_basic_one(conf: Any) -> None:
    cfg = conf(return_hydra_config=True)
    assert (
        cfg.hydra.launcher._target_ == "hydra._internal.core_plugins.basic_launcher.BasicLauncher"
    )
    assert cfg.hydra.job.chdir is False


# --- schemas --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("controller.algorithm.batchsize=8", "controller.algorithm.batchsize"),
        ("controller.algorithm.batch_size=eight", "controller.algorithm.batch_size"),
        ("trainer.total_steps=many", "trainer.total_steps"),
        ("env.context=raw", "env.context"),
        ("reward.time_source=gpu", "reward.time_source"),
        ("seed=zero", "seed"),
        ("controller.algorithm.hidden=[16,x]", "controller.algorithm.hidden"),
    ],
)
def test_schema_refuses_a_wrong_key_or_type(conf: Any, override: str, key: str) -> None:
    with pytest.raises(ConfigCompositionException) as info:
        conf(override)
    message = f"{info.value} {info.value.__cause__}"
    assert key in message


def test_schema_refuses_a_wrong_key_in_a_yaml_node() -> None:
    # what Hydra does with a file whose node has a misspelt key: merge it into the schema
    schema = OmegaConf.structured(schemas.SacControllerSchema)
    with pytest.raises(Exception, match="bacth_size") as info:
        OmegaConf.merge(schema, {"algorithm": {"bacth_size": 8}})
    assert "algorithm.bacth_size" in str(info.value)
    with pytest.raises(ValidationError, match="algorithm.tau"):
        OmegaConf.merge(schema, {"algorithm": {"tau": "fast"}})


def test_added_keys_are_refused_before_work(conf: Any) -> None:
    cfg = conf("+env.max_scan=10")  # `+` adds to a structured node; check_keys refuses it
    with pytest.raises(ConfigError, match=r"'env.max_scan'.*max_scans"):
        schemas.check_keys(cfg)


def _target(path: str) -> Any:
    module, _, name = path.rpartition(".")
    return getattr(importlib.import_module(module), name)


def _parameters(target: Any) -> set[str]:
    if dataclasses.is_dataclass(target):
        return {f.name for f in dataclasses.fields(target)}
    return set(inspect.signature(target).parameters)


#: Arguments given at build time rather than by the node (the run's seed / device, the trainer's
#: checkpointing, the objects of _partial_ nodes).
BUILD_TIME = {
    "SacAlgorithmSchema": {"seed", "device", "checkpoint_every", "num_threads"},
    "PpoAlgorithmSchema": {"seed", "device", "num_threads"},
    "StaticAlgorithmSchema": {"seed", "device", "num_threads"},
    "OnlineTrainerSchema": {"env", "algorithm", "logger", "run_dir"},
    "PpoTrainerSchema": {"env", "algorithm", "logger", "run_dir"},
    "CsvLoggerSchema": {"run_dir"},
}


@pytest.mark.parametrize(
    "schema",
    [s for _, _, s in schemas.SCHEMAS if "_target_" in {f.name for f in dataclasses.fields(s)}],
    ids=lambda s: s.__name__,
)
def test_schemas_match_their_targets(schema: type) -> None:
    fields = {f.name for f in dataclasses.fields(schema) if not f.name.startswith("_")}
    target_path = str(next(f.default for f in dataclasses.fields(schema) if f.name == "_target_"))
    if target_path.startswith("adaptive_slam.envs.race.") and not HAS_RACE:
        pytest.skip("adaptive_slam.envs.race is not written yet")
    params = _parameters(_target(target_path))
    assert fields <= params, f"{schema.__name__} has keys its target does not take"
    # and the YAML sets every one of them (nothing left to a default hidden in code)
    missing = params - fields - BUILD_TIME.get(schema.__name__, set())
    assert not missing, f"{schema.__name__} misses {missing}"


# --- end to end through the command line ----------------------------------------------------------
def _train(*args: str) -> int:
    return main(["train", *args])


def _summary(run_dir: Path) -> dict[str, Any]:
    return json.loads((run_dir / "summary.json").read_text())


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as handle:
        return list(csv.DictReader(handle))


@pytest.mark.parametrize("controller", ["sac", "eigen_context", "static"])
def test_smoke_run_on_slam2d_params(tmp_path: Path, controller: str, capsys: Any) -> None:
    rc = _train("debug=smoke", f"controller={controller}", f"hydra.run.dir={tmp_path}")
    assert rc == 0
    summary = _summary(tmp_path)
    assert (summary["env"], summary["controller"], summary["trainer"]) == (
        "slam2d_params",
        controller,
        "online",
    )
    steps = _rows(tmp_path / "steps.csv")
    assert summary["steps"] == len(steps) == (12 if controller == "static" else 20)
    # 8-step episodes (debug=smoke's env.max_steps), then the partial rest
    n = len(steps)
    assert [int(e["n_steps"]) for e in _rows(tmp_path / "episodes.csv")] == [8] * (n // 8) + [n % 8]
    assert math.isfinite(summary["mean_reward"]) and -1 <= summary["mean_reward"] <= 1
    assert summary["mean_position_error_m"] < 0.5  # the SLAM keeps tracking the hallway
    params = np.array([[float(r[k]) for k in r if k.startswith("params.")] for r in steps])
    if controller == "static":
        assert summary["grad_steps"] == 0 and np.ptp(params, axis=0).max() == 0.0
        assert not (tmp_path / "checkpoints").exists()
    else:
        # updates start once learning_starts (4) transitions are in (batches are drawn with
        # replacement, so before batch_size (8) transitions): one per scan from scan 4
        assert summary["grad_steps"] == 20 - 4 + 1 and len(_rows(tmp_path / "updates.csv")) > 0
        assert np.ptp(params, axis=0).max() > 0.0  # the random / learned actions moved them
        assert {p.name for p in (tmp_path / "checkpoints").iterdir()} >= {
            "step_0000010",
            "step_0000020",
            "last",
        }
    config = yaml.safe_load((tmp_path / ".hydra" / "config.yaml").read_text())
    context = "eigenvalues" if controller == "eigen_context" else "constrainability"
    assert config["env"]["context"] == "${controller.context}"
    assert config["controller"]["context"] == context
    out = capsys.readouterr().out
    assert f"controller={controller}" in out and str(tmp_path) in out


def test_smoke_run_resumes_from_its_checkpoint(tmp_path: Path) -> None:
    first, second = tmp_path / "first", tmp_path / "second"
    assert _train("debug=smoke", f"hydra.run.dir={first}") == 0
    resume = first / "checkpoints" / "last"
    assert (
        _train(
            "debug=smoke",
            f"hydra.run.dir={second}",
            f"trainer.resume={resume}",
            "trainer.total_steps=30",
        )
        == 0
    )
    summary = _summary(second)
    assert summary["total_steps"] == 30 and summary["run_steps"] == 10
    assert summary["grad_steps"] == _summary(first)["grad_steps"] + 10


def test_smoke_run_ppo_on_slam2d_keyframe(tmp_path: Path) -> None:
    assert _train("debug=smoke", "experiment=multitask_ppo_2d", f"hydra.run.dir={tmp_path}") == 0
    summary = _summary(tmp_path)
    assert (summary["env"], summary["controller"], summary["trainer"]) == (
        "slam2d_keyframe",
        "ppo",
        "ppo",
    )
    # two batches of 16 frames, one epoch of 16 / 8 = 2 minibatches each
    assert summary["frames"] == 32 and summary["batches"] == 2 and summary["grad_steps"] == 4
    assert len(_rows(tmp_path / "steps.csv")) == 32
    assert (tmp_path / "checkpoints" / "last").is_dir()


@pytest.mark.slow
@needs_race
def test_smoke_run_on_the_race(tmp_path: Path) -> None:
    assert _train("debug=smoke", "experiment=racing_sac", f"hydra.run.dir={tmp_path}") == 0
    summary = _summary(tmp_path)
    assert summary["env"] == "race" and summary["steps"] == 20 and summary["grad_steps"] > 0


def test_cli_refuses_a_wrong_key_naming_it(tmp_path: Path, capsys: Any) -> None:
    rc = _train("controller.algorithm.batchsize=8", f"hydra.run.dir={tmp_path}")
    err = capsys.readouterr().err
    assert rc != 0 and "controller.algorithm.batchsize" in err
    rc = _train("trainer.total_steps=many", f"hydra.run.dir={tmp_path}")
    err = capsys.readouterr().err
    assert rc != 0 and "trainer.total_steps" in err
    rc = _train("debug=smoke", "+env.max_scan=3", f"hydra.run.dir={tmp_path}")
    err = capsys.readouterr().err
    assert rc == 2 and "env.max_scan" in err
    # the SLAM's own config, checked when the env is built, before any step
    rc = _train("debug=smoke", "+env.slam.tracking.moode=scan2scan", f"hydra.run.dir={tmp_path}")
    err = capsys.readouterr().err
    assert rc == 2 and "env.slam.tracking.moode" in err
    assert not (tmp_path / "summary.json").exists()  # nothing ran


def test_cli_reports_a_mismatched_controller(tmp_path: Path, capsys: Any) -> None:
    rc = _train("debug=smoke", "env=slam2d_keyframe", "controller=sac", f"hydra.run.dir={tmp_path}")
    assert rc == 2 and "adaptive-slam train: error:" in capsys.readouterr().err


# --- sweeps and summarize -------------------------------------------------------------------------
def test_sweep_then_summarize(tmp_path: Path, capsys: Any) -> None:
    sweep = tmp_path / "sweep"
    rc = _train(
        "-m", "reward.w_res=0.5,2", "debug=smoke", "controller=static", f"hydra.sweep.dir={sweep}"
    )
    assert rc == 0
    for job, w_res in (("0", 0.5), ("1", 2.0)):
        assert (
            yaml.safe_load((sweep / job / ".hydra" / "config.yaml").read_text())["reward"]["w_res"]
            == w_res
        )
    capsys.readouterr()
    assert main(["summarize", str(sweep)]) == 0
    out = capsys.readouterr().out
    rows = summarize(sweep)
    assert [r["job"] for r in rows] == ["0", "1"] and [r["reward.w_res"] for r in rows] == [0.5, 2]
    assert all(r["status"] == "ok" and r["steps"] == 12 for r in rows)
    table = out.splitlines()
    assert table[0].split()[:3] == ["job", "status", "reward.w_res"] and len(table) == 4
    csv_rows = _rows(sweep / "summary.csv")
    assert [r["reward.w_res"] for r in csv_rows] == ["0.5", "2"]
    assert csv_rows[0]["overrides"] == "reward.w_res=0.5 debug=smoke controller=static"
    # the static reward does not depend on w_res... only through r_res: equal parameters, so the
    # same scans and stats, and the totals differ by (w − w') Σ r_res
    assert float(csv_rows[0]["mean_reward"]) != float(csv_rows[1]["mean_reward"])


@pytest.mark.slow
def test_joblib_sweep(tmp_path: Path) -> None:
    sweep = tmp_path / "sweep"
    rc = _train(
        "-m",
        "seed=0,1",
        "debug=smoke",
        "controller=static",
        "hydra/launcher=joblib",
        f"hydra.sweep.dir={sweep}",
    )
    assert rc == 0
    rows = summarize(sweep)
    assert [r["seed"] for r in rows] == [0, 1] and all(r["status"] == "ok" for r in rows)


def test_summarize_marks_a_job_without_summary(tmp_path: Path) -> None:
    for job, overrides, summary in (
        (
            "0",
            ["seed=1", "reward.w_res=0.5"],
            {"steps": 10, "mean_reward": 0.25, "env_params": {"a": 1.5}},
        ),
        ("1", ["seed=2", "+env.slam.tracking.mode=scan2scan"], None),
        ("10", ["seed=3"], {"steps": 7}),
    ):
        (tmp_path / job / ".hydra").mkdir(parents=True)
        (tmp_path / job / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
        if summary is not None:
            (tmp_path / job / "summary.json").write_text(json.dumps(summary))
    rows = summarize(tmp_path)
    assert [r["job"] for r in rows] == ["0", "1", "10"]  # numeric job order
    assert rows[0]["reward.w_res"] == 0.5 and rows[0]["env_params.a"] == 1.5
    assert rows[1]["status"] == "no summary" and rows[1]["env.slam.tracking.mode"] == "scan2scan"
    assert [r["seed"] for r in rows] == [1, 2, 3]
    path = write_rows(rows, tmp_path / "out.csv")
    assert len(_rows(path)) == 3 and _rows(path)[2]["steps"] == "7"
    table = format_table(rows).splitlines()
    assert table[0].split() == [
        "job",
        "status",
        "seed",
        "reward.w_res",
        "env.slam.tracking.mode",
        "steps",
        "mean_reward",
    ]
    with pytest.raises(ConfigError, match="no Hydra job"):
        summarize(tmp_path / "0" / ".hydra")


def test_slam_overrides_reach_the_pipeline(conf: Any) -> None:
    cfg = conf("+env.slam.tracking.mode=scan2scan", "+env.slam.map_filter.d_min_m=0.2")
    env = builders.make_env(cfg.env)
    assert isinstance(env, ParamAdaptEnv)
    config = env.pipeline.config  # type: ignore[attr-defined]
    assert config.tracking.mode == "scan2scan" and config.map_filter.d_min_m == 0.2


@pytest.mark.parametrize("experiment", options("experiment"))
@pytest.mark.parametrize("controller", ["sac", "eigen_context"])
def test_experiments_leave_the_context_to_the_controller(
    conf: Any, experiment: str, controller: str
) -> None:
    """An experiment preset must not pin the env's context: ``controller=eigen_context`` has to
    reach the env as the eigenvalue context in every preset that runs SAC."""
    if "context" not in resolved(conf(f"experiment={experiment}"))["env"]:
        # (checked first: such a preset may set keys only its own controller has)
        pytest.skip(f"{experiment}: its env has no context switch")
    cfg = resolved(conf(f"experiment={experiment}", f"controller={controller}"))
    expected = "eigenvalues" if controller == "eigen_context" else "constrainability"
    assert cfg["env"]["context"] == expected
