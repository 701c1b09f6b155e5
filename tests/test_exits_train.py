"""Issue 19, the training half: every way out of ``adaptive-slam train`` is clean.

Point 3: a bad ``trainer.resume`` (missing, not a checkpoint, truncated, another format, other
network sizes, another env or controller) is one line naming the path and what is wrong, exit 2.
Point 4: a resume into the same run dir continues its CSVs. Point 5: out-of-domain trainer values
and a resume target not beyond the checkpoint are refused naming the key. Point 10: config errors
exit 2; SIGINT / SIGTERM finish the step, write the last checkpoint and an interrupted
``summary.json`` and exit 130 / 143 without a traceback; ``keep_checkpoints`` prunes; and a run
stopped by a signal and resumed is bit-identical to an uninterrupted one (SAC and PPO).

Runs go through :func:`adaptive_slam.cli.main` in-process (``debug=smoke``), or the trainer API on
the env ``debug=smoke`` composes; signals are real ones, sent by the test to its own process
from inside the loop (right after a chosen step), handled by the trainer's handlers.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import re
import shutil
import signal
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import torch
from adaptive_slam.trainers import (
    OnlineSacTrainer,
    PpoTrainer,
    RunLogger,
    StaticController,
    builders,
    schemas,
)
from adaptive_slam.trainers.checkpoint import (
    FORMAT_VERSION,
    load_state,
    prune_checkpoints,
    save_state,
)
from hydra import compose, initialize_config_module
from omegaconf import DictConfig, OmegaConf

from adaptive_slam.cli import main
from adaptive_slam.errors import ConfigError

schemas.register_configs()

pytestmark = pytest.mark.filterwarnings(
    "ignore:(?s).*is validated against ConfigStore schema with the same name:UserWarning"
)


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def _train(run_dir: Path, *args: str) -> int:
    return main(
        ["train", "debug=smoke", "trainer.progress=false", f"hydra.run.dir={run_dir}", *args]
    )


def _one_error_line(capsys: Any) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith("adaptive-slam train: error: ")
    return lines[0]


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def _summary(run_dir: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((run_dir / "summary.json").read_text())
    return data


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished ``debug=smoke`` SAC run (20 steps, checkpoints at 10, 20 and ``last``)."""
    run_dir = tmp_path_factory.mktemp("smoke") / "run"
    assert _train(run_dir) == 0
    return run_dir


@pytest.fixture
def compose_smoke() -> Iterator[Callable[..., DictConfig]]:
    with initialize_config_module("adaptive_slam.conf", version_base="1.3"):
        yield lambda *overrides: compose("config", overrides=["debug=smoke", *overrides])


# --- point 3: a bad trainer.resume ---
def test_point3_resume_missing_dir(tmp_path: Path, capsys: Any) -> None:
    missing = tmp_path / "nowhere"
    assert _train(tmp_path / "run", f"trainer.resume={missing}") == 2
    line = _one_error_line(capsys)
    assert f"{missing}: no such checkpoint directory" in line
    assert not (tmp_path / "run").exists()  # refused before Hydra made the run dir


def test_point3_resume_not_a_checkpoint_dir(smoke_run: Path, tmp_path: Path, capsys: Any) -> None:
    assert _train(tmp_path / "run", f"trainer.resume={smoke_run}") == 2  # the run dir itself
    assert f"{smoke_run}: not a checkpoint directory (no state.pt" in _one_error_line(capsys)


def test_point3_resume_truncated_state(smoke_run: Path, tmp_path: Path, capsys: Any) -> None:
    ckpt = tmp_path / "ckpt"
    shutil.copytree(smoke_run / "checkpoints" / "last", ckpt)
    data = (ckpt / "state.pt").read_bytes()
    (ckpt / "state.pt").write_bytes(data[: len(data) // 2])
    assert _train(tmp_path / "run", f"trainer.resume={ckpt}") == 2
    line = _one_error_line(capsys)
    assert f"{ckpt / 'state.pt'}: cannot be read, truncated or not a checkpoint" in line


def test_point3_resume_unversioned_checkpoint(smoke_run: Path, tmp_path: Path, capsys: Any) -> None:
    ckpt = tmp_path / "ckpt"
    shutil.copytree(smoke_run / "checkpoints" / "last", ckpt)
    state = load_state(ckpt)
    del state["format"]  # as every checkpoint written before the format version
    save_state(ckpt, state)
    assert _train(tmp_path / "run", f"trainer.resume={ckpt}", "trainer.total_steps=30") == 2
    line = _one_error_line(capsys)
    assert "checkpoint format none (written before checkpoints were versioned), this " in line
    assert f"reads {FORMAT_VERSION}" in line


def test_point3_resume_other_network_sizes(smoke_run: Path, tmp_path: Path, capsys: Any) -> None:
    ckpt = smoke_run / "checkpoints" / "last"
    args = (
        f"trainer.resume={ckpt}",
        "trainer.total_steps=30",
        "controller.algorithm.hidden=[32,32]",
    )
    assert _train(tmp_path / "run", *args) == 2
    line = _one_error_line(capsys)
    assert str(ckpt) in line
    assert "hidden=[16, 16], this run has controller.algorithm.hidden=[32, 32]" in line
    assert not (tmp_path / "run").exists()


def test_point3_resume_other_env_or_controller(
    smoke_run: Path, tmp_path: Path, capsys: Any
) -> None:
    ckpt = smoke_run / "checkpoints" / "last"
    # eigen_context is SAC on another state score: found once the env gives its specs
    args = (f"trainer.resume={ckpt}", "trainer.total_steps=30", "controller=eigen_context")
    assert _train(tmp_path / "eigen", *args) == 2
    line = _one_error_line(capsys)
    assert f"{ckpt}: checkpoint of context='constrainability'" in line
    assert "this run has context='eigenvalues'" in line
    assert not (tmp_path / "eigen" / "steps.csv").exists()  # nothing ran
    # PPO cannot resume a SAC checkpoint: refused before any work
    args = (f"trainer.resume={ckpt}", "trainer.total_frames=64", "experiment=multitask_ppo_2d")
    assert _train(tmp_path / "ppo", *args) == 2
    line = _one_error_line(capsys)
    assert f"{ckpt}: checkpoint of algorithm='sac_online'" in line
    assert not (tmp_path / "ppo").exists()


# --- point 4: a resume into the same run dir continues its CSVs ---
def test_point4_resume_into_the_same_run_dir_appends(smoke_run: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    shutil.copytree(smoke_run, run)
    before = {name: _rows(run / name) for name in ("steps.csv", "episodes.csv", "updates.csv")}
    assert len(before["steps.csv"]) == 20
    args = (f"trainer.resume={run / 'checkpoints' / 'last'}", "trainer.total_steps=30")
    assert _train(run, *args) == 0
    steps = _rows(run / "steps.csv")
    assert [int(r["step"]) for r in steps] == list(range(1, 31))
    assert steps[:20] == before["steps.csv"]  # the old rows, unchanged, then the new ones
    updates = _rows(run / "updates.csv")
    assert updates[: len(before["updates.csv"])] == before["updates.csv"]
    assert len(updates) == len(before["updates.csv"]) + 10
    # the partial episode the first run closed (complete 0) is continued and logged whole
    episodes = _rows(run / "episodes.csv")
    assert [int(e["n_steps"]) for e in before["episodes.csv"]] == [8, 8, 4]
    assert episodes[:2] == before["episodes.csv"][:2]
    assert [int(e["n_steps"]) for e in episodes] == [8, 8, 8, 6]
    assert _summary(run)["steps"] == 30


def test_point4_resume_from_an_older_checkpoint_keeps_the_later_rows(
    smoke_run: Path, tmp_path: Path
) -> None:
    run = tmp_path / "run"
    shutil.copytree(smoke_run, run)
    before = _rows(run / "steps.csv")
    args = (f"trainer.resume={run / 'checkpoints' / 'step_0000010'}", "trainer.total_steps=25")
    assert _train(run, *args) == 0
    steps = _rows(run / "steps.csv")
    assert [int(r["step"]) for r in steps] == list(range(1, 26))
    assert steps[:10] == before[:10]
    # the 10 rows after the checkpoint are not continued, but nothing is lost
    assert _rows(run / "steps.before_resume_10.csv") == before


# --- point 5: values outside their domain ---
def test_point5_negative_total_steps_is_refused(tmp_path: Path, capsys: Any) -> None:
    assert _train(tmp_path / "run", "trainer.total_steps=-5") == 2
    assert _one_error_line(capsys).endswith("trainer.total_steps=-5: must be >= 1")
    assert not (tmp_path / "run").exists()


def test_point5_resume_target_not_beyond_the_checkpoint(
    smoke_run: Path, tmp_path: Path, capsys: Any
) -> None:
    ckpt = smoke_run / "checkpoints" / "last"
    for target in (10, 20):
        assert (
            _train(tmp_path / "run", f"trainer.resume={ckpt}", f"trainer.total_steps={target}") == 2
        )
        line = _one_error_line(capsys)
        assert f"trainer.total_steps={target}: the checkpoint {ckpt} is at total_steps 20" in line
    assert not (tmp_path / "run").exists()


#: The train schemas whose numbers are the trainer's own settings.
TRAINER_SCHEMAS = {
    "trainer": schemas.OnlineTrainerSchema,
    "controller.algorithm": schemas.SacAlgorithmSchema,
    "encoder": schemas.SharedTemporalEncoderSchema,
    "logger": schemas.CsvLoggerSchema,
}


def _out_of_domain(domain: dict[str, Any]) -> float | None:
    if domain.get("ge") is not None:
        return float(domain["ge"]) - 1
    if domain.get("gt") is not None:
        return float(domain["gt"])
    if domain.get("le") is not None:
        return float(domain["le"]) + 1
    return None


def _numeric_fields(schema: type) -> list[dataclasses.Field[Any]]:
    return [
        f
        for f in dataclasses.fields(schema)
        if any(t in str(f.type) for t in ("int", "float")) and not f.name.startswith("_")
    ]


@pytest.mark.parametrize(
    "schema", [*TRAINER_SCHEMAS.values(), schemas.PpoTrainerSchema, schemas.PpoAlgorithmSchema]
)
def test_point5_every_numeric_trainer_setting_has_a_domain(schema: type) -> None:
    fields = _numeric_fields(schema)
    assert fields
    for f in fields:
        assert "domain" in f.metadata, f"{schema.__name__}.{f.name} has no domain"


@pytest.mark.parametrize("prefix", list(TRAINER_SCHEMAS))
def test_point5_out_of_domain_values_name_the_key(
    compose_smoke: Callable[..., DictConfig], prefix: str
) -> None:
    base = compose_smoke()
    builders.validate(base)
    for f in _numeric_fields(TRAINER_SCHEMAS[prefix]):
        bad = _out_of_domain(f.metadata["domain"])
        values: list[float] = [] if bad is None else [bad]
        if "float" in str(f.type):
            values += [math.nan, math.inf]
        assert values, f"{prefix}.{f.name}: no value outside its domain to try"
        for value in values:
            cfg = base.copy()
            item = int(value) if "int" in str(f.type) and math.isfinite(value) else value
            OmegaConf.update(cfg, f"{prefix}.{f.name}", [item] if "list" in str(f.type) else item)
            with pytest.raises(ConfigError, match="^" + re.escape(f"{prefix}.{f.name}=")):
                builders.validate(cfg)


# --- point 10: config errors, signals, pruning ---
def test_point10_config_errors_exit_2(tmp_path: Path, capsys: Any) -> None:
    assert _train(tmp_path / "run", "trainer.total_steps=many") == 2
    line = _one_error_line(capsys)
    assert "trainer.total_steps=many" in line and "full_key: trainer.total_steps" in line
    assert _train(tmp_path / "run", "+trainer.total_step=5") == 2
    assert "unknown config key 'trainer.total_step'" in _one_error_line(capsys)
    assert not (tmp_path / "run").exists()


def test_point10_sweep_config_errors_exit_2(tmp_path: Path, capsys: Any) -> None:
    # every job of a -m sweep is composed and checked before the first one starts
    sweep = tmp_path / "sweep"
    args = ["-m", f"hydra.sweep.dir={sweep}", "controller.algorithm.tau=0.5,2"]
    assert main(["train", "debug=smoke", *args]) == 2
    line = _one_error_line(capsys)
    assert "controller.algorithm.tau=2.0: must be <= 1 (sweep job " in line
    assert line.endswith("controller.algorithm.tau=2)")
    assert not sweep.exists()


def _signal_at(
    monkeypatch: pytest.MonkeyPatch, target: Any, count: str, at: int, sig: signal.Signals
) -> None:
    """Send ``sig`` to this process (a real signal, to the trainer's real handler) right after
    the ``collect`` call of ``target`` (a trainer class, or one trainer) that brings its counter
    ``count`` to ``at``."""
    original = target.collect

    def collect(*args: Any, **kwargs: Any) -> Any:
        out = original(*args, **kwargs)
        trainer = args[0] if isinstance(target, type) else target
        if getattr(trainer, count) == at:
            os.kill(os.getpid(), sig)
        return out

    monkeypatch.setattr(target, "collect", collect)


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_point10_signal_writes_last_checkpoint_and_summary(
    tmp_path: Path, capsys: Any, monkeypatch: pytest.MonkeyPatch, sig: signal.Signals, code: int
) -> None:
    _signal_at(monkeypatch, OnlineSacTrainer, "total_steps", 13, sig)
    run = tmp_path / "run"
    assert _train(run, "trainer.total_steps=1000") == code
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.strip().splitlines() == [
        f"adaptive-slam train: stopped by {sig.name}: summary.json marked interrupted; "
        f"resume with trainer.resume={run / 'checkpoints' / 'last'}"
    ]
    summary = _summary(run)
    assert summary["interrupted"] is True and summary["signal"] == sig.name
    # the step under way when the signal came was finished, and nothing after it
    assert summary["total_steps"] == 13 and len(_rows(run / "steps.csv")) == 13
    assert load_state(run / "checkpoints" / "last")["counters"]["total_steps"] == 13
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handlers restored


def test_point10_signal_stops_a_static_run_with_its_summary(
    tmp_path: Path, capsys: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = []
    original = StaticController.act

    def act(self: StaticController, td: Any) -> Any:
        calls.append(1)
        out = original(self, td)
        if len(calls) == 5:
            os.kill(os.getpid(), signal.SIGINT)
        return out

    monkeypatch.setattr(StaticController, "act", act)
    run = tmp_path / "run"
    assert _train(run, "controller=static", "trainer.total_steps=1000") == 130
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.strip().splitlines() == [
        "adaptive-slam train: stopped by SIGINT: summary.json marked interrupted"
    ]
    summary = _summary(run)
    assert summary["interrupted"] is True and summary["steps"] == 5 == len(calls)


def test_point10_keep_checkpoints_prunes(tmp_path: Path) -> None:
    run = tmp_path / "run"
    args = ("trainer.checkpoint_every=2", "trainer.keep_checkpoints=2")
    assert _train(run, *args) == 0
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == [
        "last",
        "step_0000018",
        "step_0000020",
    ]
    assert prune_checkpoints(run / "checkpoints", None) == []  # null keeps them all
    assert [p.name for p in prune_checkpoints(run / "checkpoints", 0)] == [
        "step_0000018",
        "step_0000020",
    ]
    assert [p.name for p in (run / "checkpoints").iterdir()] == ["last"]


# --- resume after a signal is bit-identical ---
def _resume_matches(
    make: Callable[[Path | None, RunLogger], Any],
    load: Callable[[Path, RunLogger], Any],
    run: Callable[[Any], dict[str, Any]],
    stop: Callable[[Any], None],
    tmp_path: Path,
    action_keys: Callable[[str], bool],
) -> Any:
    """An uninterrupted run, and one stopped by SIGINT (``stop(trainer)`` arms it) then resumed
    into its own run dir: their logged actions, rewards and update rows must be equal bit for
    bit. Returns the uninterrupted and the resumed trainer."""
    whole = make(None, RunLogger(tmp_path / "whole", plots=False))
    run(whole)
    stopped = make(tmp_path / "split" / "checkpoints", RunLogger(tmp_path / "split", plots=False))
    stop(stopped)
    summary = run(stopped)
    assert summary["interrupted"] is True and summary["signal"] == "SIGINT"
    resumed = load(
        tmp_path / "split" / "checkpoints" / "last", RunLogger(tmp_path / "split", plots=False)
    )
    assert run(resumed)["interrupted"] is False
    a, b = _rows(tmp_path / "whole" / "steps.csv"), _rows(tmp_path / "split" / "steps.csv")
    assert len(a) == len(b)
    keys = [k for k in a[0] if action_keys(k) or k in ("reward", "step", "episode")]
    assert [{k: r[k] for k in keys} for r in a] == [{k: r[k] for k in keys} for r in b]
    ua, ub = _rows(tmp_path / "whole" / "updates.csv"), _rows(tmp_path / "split" / "updates.csv")
    loss_keys = [k for k in ua[0] if k.startswith("loss_")]
    assert [{k: r[k] for k in loss_keys} for r in ua] == [{k: r[k] for k in loss_keys} for r in ub]
    return whole, resumed


def test_point10_sac_resume_after_sigint_is_bit_identical(
    compose_smoke: Callable[..., DictConfig], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = compose_smoke()
    sac = builders.make_algorithm(cfg.controller, seed=0, device="cpu")

    def make(ckpt: Path | None, logger: RunLogger) -> OnlineSacTrainer:
        return OnlineSacTrainer(builders.make_env(cfg.env), sac, logger, ckpt)

    def load(path: Path, logger: RunLogger) -> OnlineSacTrainer:
        return OnlineSacTrainer.load(path, builders.make_env(cfg.env), sac, logger, path.parent)

    # scan 13: five steps into the second 8-step episode, between two gradient steps
    def stop(trainer: OnlineSacTrainer) -> None:
        _signal_at(monkeypatch, trainer, "total_steps", 13, signal.SIGINT)

    whole, resumed = _resume_matches(
        make,
        load,
        lambda t: t.run(26),
        stop,
        tmp_path,
        lambda k: k.startswith(("action", "params.")),
    )
    assert resumed.grad_steps == whole.grad_steps
    for (name, p), (_, q) in zip(
        whole.loss.named_parameters(), resumed.loss.named_parameters(), strict=True
    ):
        assert torch.equal(p, q), name


def test_point10_ppo_resume_after_sigint_is_bit_identical(
    compose_smoke: Callable[..., DictConfig], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = compose_smoke("experiment=multitask_ppo_2d", "env.max_steps=10")
    ppo = builders.make_algorithm(cfg.controller, seed=0, device="cpu")

    def make(ckpt: Path | None, logger: RunLogger) -> PpoTrainer:
        return PpoTrainer(builders.make_env(cfg.env), ppo, logger, ckpt)

    def load(path: Path, logger: RunLogger) -> PpoTrainer:
        return PpoTrainer.load(path, builders.make_env(cfg.env), ppo, logger, path.parent)

    # after the first 16-frame batch: six frames into the second 10-step episode
    def stop(trainer: PpoTrainer) -> None:
        _signal_at(monkeypatch, trainer, "frames", 16, signal.SIGINT)

    whole, resumed = _resume_matches(
        make, load, lambda t: t.run(48), stop, tmp_path, lambda k: k.startswith("p_")
    )
    assert resumed.optim_steps == whole.optim_steps
    for p, q in zip(whole.loss.parameters(), resumed.loss.parameters(), strict=True):
        assert torch.equal(p, q)
