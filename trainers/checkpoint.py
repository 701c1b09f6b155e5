"""Atomic checkpoint directories: a trainer's state dicts, RNG states and replay buffer on disk.

A checkpoint is a directory. It is written in full into a hidden temporary sibling and renamed onto
its final name only once every file is in place, so a crash mid-save never leaves a half-written
checkpoint behind (the previous one, if any, survives until the new one is complete). Torch objects
go through ``torch.save`` / ``torch.load``; the replay buffer through its own ``dumps`` / ``loads``
(memory-mapped tensors, so a 100k-transition buffer is written without pickling).

Every ``state.pt`` holds ``"format": FORMAT_VERSION`` and the sizes its networks were built with;
:func:`read_checkpoint` refuses a directory that is missing, holds no ``state.pt``, or whose
``state.pt`` is unreadable (truncated, another file) or of another format, and
:func:`check_checkpoint` one of another algorithm, env or network sizes — each as one
:class:`~adaptive_slam.errors.InputFormatError` naming the path and what is wrong.
:func:`prune_checkpoints` keeps the newest ``step_*`` directories of a run.
"""

from __future__ import annotations

import contextlib
import os
import random
import re
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torchrl.data import ReplayBuffer

from adaptive_slam.errors import InputFormatError

__all__ = [
    "FORMAT_VERSION",
    "atomic_dir",
    "capture_rng_state",
    "check_checkpoint",
    "dump_replay_buffer",
    "load_replay_buffer",
    "load_state",
    "prune_checkpoints",
    "read_checkpoint",
    "restore_rng_state",
    "save_state",
]

STATE_FILE = "state.pt"
REPLAY_DIR = "replay_buffer"
#: Written into every ``state.pt``; bumped when its layout changes (1: the first versioned one).
FORMAT_VERSION = 1
#: Names of the periodic checkpoint directories (``last`` is never pruned).
STEP_DIR = re.compile(r"step_\d+")


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """Yield an empty temporary directory beside ``path``; on success it replaces ``path``.

    On an exception the temporary directory is removed and ``path`` is left as it was. An existing
    ``path`` is first moved aside and deleted only after the rename succeeded, so there is always
    one complete checkpoint on disk (``os.replace`` cannot rename onto a non-empty directory).
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tag = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp = target.parent / f".{target.name}.tmp-{tag}"
    tmp.mkdir()
    try:
        yield tmp
        old = None
        if target.exists():
            old = target.parent / f".{target.name}.old-{tag}"
            os.replace(target, old)
        os.replace(tmp, target)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def save_state(directory: Path, state: dict[str, Any], name: str = STATE_FILE) -> Path:
    """``torch.save`` a dict of state dicts / tensors / plain values into ``directory / name``."""
    out = Path(directory) / name
    torch.save(state, out)
    return out


def load_state(directory: str | Path, name: str = STATE_FILE) -> dict[str, Any]:
    """Load what :func:`save_state` wrote (full unpickling: only load checkpoints you wrote)."""
    # weights_only=False: the state holds numpy / python RNG states and plain dicts, which the
    # restricted unpickler rejects; checkpoints are this program's own output.
    state: dict[str, Any] = torch.load(
        Path(directory) / name, map_location="cpu", weights_only=False
    )
    return state


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """``state.pt`` of the checkpoint directory ``path``, checked to be one this program wrote in
    the current format; anything else raises :class:`InputFormatError` naming ``path``."""
    directory = Path(path)
    if not directory.exists():
        raise InputFormatError(directory, None, "no such checkpoint directory")
    if not directory.is_dir():
        raise InputFormatError(directory, None, "not a checkpoint directory (a file)")
    state_file = directory / STATE_FILE
    if not state_file.is_file():
        raise InputFormatError(
            directory, None, f"not a checkpoint directory (no {STATE_FILE} in it)"
        )
    try:
        state = load_state(directory)
    except Exception as exc:  # torch.load: EOFError, RuntimeError, UnpicklingError, zip errors...
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputFormatError(
            state_file, None, f"cannot be read, truncated or not a checkpoint ({reason})"
        ) from None
    if not isinstance(state, dict):
        raise InputFormatError(state_file, None, "not a checkpoint (no state dict)")
    version = state.get("format")
    if version != FORMAT_VERSION:
        found = "none (written before checkpoints were versioned)" if version is None else version
        raise InputFormatError(
            state_file, None, f"checkpoint format {found}, this version reads {FORMAT_VERSION}"
        )
    return state


def check_checkpoint(path: str | Path, state: dict[str, Any], expected: dict[str, Any]) -> None:
    """Raise :class:`InputFormatError` naming ``path`` when an entry of ``state["spec"]`` (the
    algorithm, env and network sizes a checkpoint was written with) differs from ``expected``."""
    saved = state.get("spec", {})
    for key, want in expected.items():
        have = saved.get(key)
        if _plain(have) != _plain(want):
            raise InputFormatError(
                Path(path),
                None,
                f"checkpoint of {key}={_plain(have)!r}, this run has {key}={_plain(want)!r}",
            )


def _plain(value: Any) -> Any:
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    return value


def prune_checkpoints(directory: str | Path, keep: int | None) -> list[Path]:
    """Delete all but the ``keep`` newest ``step_*`` directories under ``directory`` (``last`` and
    anything else stay; ``None`` keeps all); returns the deleted paths."""
    if keep is None:
        return []
    root = Path(directory)
    if not root.is_dir():
        return []
    steps = sorted(p for p in root.iterdir() if p.is_dir() and STEP_DIR.fullmatch(p.name))
    doomed = steps[: max(len(steps) - int(keep), 0)]
    for p in doomed:
        shutil.rmtree(p, ignore_errors=True)
    return doomed


def dump_replay_buffer(rb: ReplayBuffer, directory: Path, name: str = REPLAY_DIR) -> Path | None:
    """Write the buffer's storage, sampler, writer and generator under ``directory / name``.

    Returns the folder, or ``None`` (nothing written) while the buffer is empty: a lazy storage has
    no tensors to dump before its first write.
    """
    if len(rb) == 0:
        return None
    out = Path(directory) / name
    rb.dumps(out)
    return out


def load_replay_buffer(rb: ReplayBuffer, directory: str | Path, name: str = REPLAY_DIR) -> bool:
    """Fill ``rb`` (built with the same storage / sampler / writer types) from a dump; returns
    whether there was one."""
    src = Path(directory) / name
    if not src.exists():
        return False
    try:
        rb.loads(src)
    except Exception as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputFormatError(src, None, f"replay buffer cannot be read ({reason})") from None
    return True


def capture_rng_state() -> dict[str, Any]:
    """The global torch (CPU and, when initialised, CUDA), numpy and python RNG states."""
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        # the legacy global generator on purpose: it is what third-party code seeds and draws from
        "numpy": np.random.get_state(),  # noqa: NPY002
        "python": random.getstate(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng_state(state: dict[str, Any]) -> None:
    """Restore what :func:`capture_rng_state` returned."""
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])  # noqa: NPY002
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
