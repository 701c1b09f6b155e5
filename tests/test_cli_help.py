"""The command line's help as users expect: every flag explained, defaults and choices shown,
two examples per command, no RST markup, and ``train --help`` listing only the groups a user
picks (with their option files)."""

from __future__ import annotations

import argparse
import re
from typing import Any

import pytest

from adaptive_slam.cli import _compose, build_parser, main
from adaptive_slam.conf_files import group_options

COMMANDS = ["slam2d", "icp-ab", "localize", "summarize"]
USER_GROUPS = [
    "env",
    "controller",
    "trainer",
    "reward",
    "encoder",
    "logger",
    "experiment",
    "debug",
    "hydra/launcher",
]


def _help(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--help"])
    assert exc.value.code == 0
    return capsys.readouterr().out


def _check_text(text: str) -> None:
    assert "default" in text
    assert "Examples:" in text
    examples = text.split("Examples:", 1)[1]
    assert len(re.findall(r"^\s+adaptive-slam \S", examples, flags=re.M)) >= 2
    for markup in ("``", ":class:", ":func:", ":mod:", ":meth:"):
        assert markup not in text, markup


@pytest.mark.parametrize("command", ["", *COMMANDS])
def test_help_of_each_command(capsys: pytest.CaptureFixture[str], command: str) -> None:
    text = _help(capsys, *([command] if command else []))
    _check_text(text)


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


@pytest.mark.parametrize("command", COMMANDS)
def test_every_flag_has_help_text(command: str) -> None:
    for action in _subparsers()[command]._actions:
        assert action.help and action.help.strip(), f"{command} {action.option_strings}"


def test_slam2d_help_shows_the_composed_defaults(capsys: pytest.CaptureFixture[str]) -> None:
    text = " ".join(_help(capsys, "slam2d").split())  # argparse wraps the lines
    cfg: dict[str, Any] = _compose("slam2d", [])
    tracking = cfg["slam"]["tracking"]
    assert "--variant {svd,gn_p2p,gn_p2pl}" in text and "--mode {scan2scan,scan2map}" in text
    assert f"(default: {tracking['variant']})" in text
    assert f"(default: {tracking['mode']})" in text
    assert f"(default: {cfg['log']})" in text and f"(default: {cfg['out']})" in text
    assert "(default: None)" not in text  # a config-backed flag shows its value in words


def test_localize_help_lists_the_frontend_files(capsys: pytest.CaptureFixture[str]) -> None:
    files = group_options("env/frontend")
    assert {"initial_tuned", "conservative"} <= set(files)
    text = " ".join(_help(capsys, "localize").split())
    assert "--params {" + ",".join(files) + "}" in text
    assert "(default: initial_tuned)" in text
    cfg: dict[str, Any] = _compose("localize", [])
    assert f"(default: {cfg['scenario']['track']})" in text
    assert f"(default: {cfg['laps']})" in text


def test_localize_refuses_an_unknown_params_file(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["localize", "--params", "no_such_frontend"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'no_such_frontend'" in err and "initial_tuned" in err
    assert "Traceback" not in err


def _group_lines(text: str) -> dict[str, str]:
    section = text.split("== Configuration groups ==", 1)[1].split("== Config ==", 1)[0]
    rows = (line.split(None, 1) for line in section.splitlines() if line.startswith("  "))
    return {row[0]: row[1] for row in rows if len(row) == 2}


def test_train_help_lists_the_user_facing_groups_only(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "--help"]) == 0
    text = capsys.readouterr().out
    _check_text(text)
    groups = _group_lines(text)
    assert list(groups) == USER_GROUPS
    for group in USER_GROUPS[:-1]:  # each app group lists exactly its option files
        listed = [name.strip("[]") for name in groups[group].split(", ")]
        assert [n for n in listed if n != "none"] == group_options(group), group
    assert "[slam2d_params]" in groups["env"] and "[sac]" in groups["controller"]
    assert groups["experiment"].startswith("[none]")
    assert {"basic", "joblib", "submitit_local", "submitit_slurm"} <= {
        name.strip("[]") for name in groups["hydra/launcher"].split(", ")
    }
    assert "debug_controller" not in text and "frontend:" not in text
    assert "_schema" not in text  # the ConfigStore's schema nodes are not options


def test_train_help_marks_the_options_the_overrides_chose(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["train", "env=race", "debug=smoke", "--help"]) == 0
    groups = _group_lines(capsys.readouterr().out)
    assert "[race]" in groups["env"] and "[racing]" in groups["reward"]
    assert groups["debug"] == "[smoke]"
