"""Atomic checkpoint directories: a trainer's state dicts, RNG states and replay buffer on disk.

A checkpoint is a directory. It is written in full into a hidden temporary sibling and renamed onto
its final name only once every file is in place, so a crash mid-save never leaves a half-written
checkpoint behind (the previous one, if any, survives until the new one is complete). Torch objects
go through ``torch.save`` / ``torch.load``; the replay buffer through its own ``dumps`` / ``loads``
(memory-mapped tensors, so a 100k-transition buffer is written without pickling).
"""

from __future__ import annotations

import contextlib
import os
import random
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torchrl.data import ReplayBuffer

__all__ = [
    "atomic_dir",
    "capture_rng_state",
    "dump_replay_buffer",
    "load_replay_buffer",
    "load_state",
    "restore_rng_state",
    "save_state",
]

STATE_FILE = "state.pt"
REPLAY_DIR = "replay_buffer"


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
    rb.loads(src)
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
