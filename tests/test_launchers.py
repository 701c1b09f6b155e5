"""Sweeps beyond Hydra's basic launcher: a 2-job multirun through the submitit launcher in its
local mode (``hydra/launcher=submitit_local``: each job submitted, pickled, run in its own process
and its result read back, the code path of ``submitit_slurm`` on a cluster) writes both jobs'
outputs, which ``summarize`` collects."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from adaptive_slam.cli import main

pytest.importorskip("hydra_plugins.hydra_submitit_launcher")


@pytest.mark.slow  # about 25 s on an idle 2-core machine, 100 s under other processes' load
def test_a_two_job_sweep_through_submitit_local(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sweep = tmp_path / "sweep"
    argv = [
        "-m",
        "seed=0,1",
        "debug=smoke",
        "controller=static",
        "hydra/launcher=submitit_local",
        f"hydra.sweep.dir={sweep}",
    ]
    out = subprocess.run(
        [sys.executable, "-m", "adaptive_slam", "train", *argv],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "Submitit 'local' sweep output dir" in out.stdout + out.stderr
    for job, seed in ((0, 0), (1, 1)):
        summary = json.loads((sweep / str(job) / "summary.json").read_text())
        assert summary["seed"] == seed and summary["controller"] == "static"
        assert summary["steps"] > 0 and summary["interrupted"] is False
        for key in ("mean_reward", "mean_icp_ms", "mean_position_error_m"):
            assert math.isfinite(summary[key]), key
        assert (sweep / str(job) / "steps.csv").stat().st_size > 0
    # each job went through submitit: its own job folder, its pickled result, its log
    results = sorted(sweep.glob(".submitit/*/*_result.pkl"))
    assert len(results) == 2 and len({p.parent for p in results}) == 2
    for result in results:
        log = result.with_name(result.name.replace("_result.pkl", "_log.out"))
        assert "Job completed successfully" in log.read_text()
    # and the sweep collects into one table of both jobs
    assert main(["summarize", str(sweep)]) == 0
    assert "(2 jobs)" in capsys.readouterr().out


@pytest.mark.filterwarnings("ignore:(?s).*is validated against ConfigStore schema")
def test_the_readme_slurm_command_makes_a_valid_sbatch_script(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``hydra/launcher=submitit_slurm`` with the README's keys: every key of the file is a
    parameter submitit's Slurm executor takes (an unknown one fails at submission), and the
    partition and time limit reach the sbatch script. The executor is built as the plugin's
    ``launch`` builds it; only the presence of ``srun`` is faked (no cluster here)."""
    import submitit
    from adaptive_slam.trainers.schemas import register_configs
    from hydra import compose, initialize_config_module
    from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf
    from omegaconf import OmegaConf

    register_configs()
    fake = tmp_path / "bin"
    fake.mkdir()
    (fake / "srun").write_text("#!/bin/sh\nexit 1\n")
    (fake / "srun").chmod(0o755)
    monkeypatch.setenv("PATH", f"{fake}:{Path(sys.executable).parent}:/usr/bin:/bin")
    overrides = [
        "hydra/launcher=submitit_slurm",
        "hydra.launcher.partition=cpu",
        "hydra.launcher.timeout_min=600",
        f"hydra.sweep.dir={tmp_path / 'sweep'}",
    ]
    with initialize_config_module("adaptive_slam.conf", version_base="1.3"):
        cfg = compose("config", overrides=overrides, return_hydra_config=True)
    params = OmegaConf.to_container(cfg.hydra.launcher, resolve=True)
    assert isinstance(params, dict)
    assert str(params.pop("_target_")).endswith("submitit_launcher.SlurmLauncher")
    executor = submitit.AutoExecutor(
        cluster="slurm",
        folder=params.pop("submitit_folder"),
        slurm_max_num_timeout=params.pop("max_num_timeout"),
    )
    base = set(OmegaConf.structured(BaseQueueConf).keys())
    executor.update_parameters(**{k if k in base else f"slurm_{k}": v for k, v in params.items()})
    script = executor._executor._make_submission_file_text("python -c pass", "uid")
    for line in ("--partition=cpu", "--time=600", "--cpus-per-task=2", "--job-name=train"):
        assert f"#SBATCH {line}" in script, line
