"""Atomic file output: write to a temporary file in the same folder, then rename.

A crash or an exception while writing never leaves a half-written output behind.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=target.suffix, dir=target.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # mkstemp creates 0600 files; give the output the permissions a plain open() would
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_path, 0o666 & ~umask)
        os.replace(tmp_path, target)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "w") -> Iterator[IO[Any]]:
    """Open a temporary file for writing; it replaces ``path`` only when the block succeeds."""
    with atomic_path(path) as tmp, open(tmp, mode) as handle:
        yield handle


def write_json(path: str | Path, data: Any) -> None:
    """Write ``data`` as indented JSON, atomically."""
    with atomic_open(path) as handle:
        json.dump(data, handle, indent=2, sort_keys=True)
        handle.write("\n")


#: Hidden file in an output directory listing the files of the set last moved in.
MANIFEST = ".adaptive-slam-outputs.json"


def _output_error(path: Path, exc: OSError) -> Exception:
    from adaptive_slam.errors import OutputError

    reason = exc.strerror or type(exc).__name__
    return OutputError(f"output {path}: {reason}")


def prepare_output_dir(path: str | Path) -> Path:
    """Create ``path`` (and its parents) and prove that files can be created in it; raise
    :class:`~adaptive_slam.errors.OutputError` naming the path otherwise. Call it before any
    work, so that a bad ``--out`` never costs a run."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        from adaptive_slam.errors import OutputError

        raise OutputError(f"output {out}: exists and is not a directory")
    created = [p for p in (out, *out.parents) if not os.path.lexists(p)]
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-test.", dir=out)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        _remove_empty(created)
        raise _output_error(out, exc) from None
    return out


def _remove_empty(folders: list[Path]) -> None:
    """Remove ``folders`` (innermost first) while they are empty."""
    for folder in folders:
        try:
            folder.rmdir()
        except OSError:
            break


class OutputSet:
    """The files of one run, written into a staging directory and moved into ``out`` together.

    Opening the set validates ``out`` (:func:`prepare_output_dir`) and creates the staging
    directory beside it (inside it, hidden, where the parent is not writable). Write every
    output under :attr:`staging`; :meth:`commit` then moves them into ``out`` with ``last``
    (``metrics.json``) moved last, so that a reader who sees ``last`` knows that every file
    beside it comes from the same run. Before anything is moved, the previous set's files are
    moved aside (``last`` first) and put back if a move fails; files of the previous set (per
    the hidden manifest) that the new set does not have are removed. A run that fails before
    :meth:`commit` (or a commit that fails) leaves the previous set whole. Used as a context
    manager, the staging directory is removed on exit in every case.
    """

    def __init__(self, out: str | Path, last: str = "metrics.json") -> None:
        out = Path(out)
        # the folders this set creates, removed again (when empty) if it is never committed
        self._created = [p for p in (out, *out.parents) if not os.path.lexists(p)]
        self.out = prepare_output_dir(out)
        self.last = last
        self.committed = False
        self.staging = self.out / ".never-created"
        try:
            self.staging = self._make_temp_dir("staging")
        except BaseException:
            self.discard()
            raise

    def _make_temp_dir(self, what: str) -> Path:
        try:
            beside = self.out.absolute()
            return Path(tempfile.mkdtemp(prefix=f".{beside.name}.{what}.", dir=beside.parent))
        except OSError:
            try:
                return Path(tempfile.mkdtemp(prefix=f".{what}.", dir=self.out))
            except OSError as exc:
                raise _output_error(self.out, exc) from None

    def __enter__(self) -> OutputSet:
        return self

    def __exit__(self, *exc: object) -> None:
        self.discard()

    def path(self, name: str) -> Path:
        """Where to write output ``name`` (relative to the set) before the commit."""
        return self.staging / name

    @contextlib.contextmanager
    def writing(self) -> Iterator[Path]:
        """A block that writes the outputs into :attr:`staging`: an ``OSError`` there (a full
        disk, a quota) becomes an :class:`~adaptive_slam.errors.OutputError` naming the file."""
        try:
            yield self.staging
        except OSError as exc:
            where = Path(exc.filename) if exc.filename else self.staging
            if where.is_relative_to(self.staging):  # name the output, not the staging folder
                rel = [p for p in where.relative_to(self.staging).parts if not p.startswith(".")]
                where = self.out.joinpath(*rel)
            raise _output_error(where, exc) from None

    def discard(self) -> None:
        """Remove the staging directory (the previous set in ``out`` is not touched) and, if
        nothing was committed, the folders that opening the set created."""
        shutil.rmtree(self.staging, ignore_errors=True)
        if not self.committed:
            _remove_empty(self._created)

    def _previous(self) -> list[str]:
        try:
            names = json.loads((self.out / MANIFEST).read_text())
        except (OSError, ValueError):
            return []
        if not isinstance(names, list):
            return []
        return [
            n
            for n in names
            if isinstance(n, str) and n not in ("", ".", "..", MANIFEST) and Path(n).name == n
        ]

    def commit(self) -> dict[str, Path]:
        """Move the staged files into ``out`` (see the class docstring); their final paths."""
        names = sorted(p.name for p in self.staging.iterdir())
        if self.last in names:  # moved last
            names.remove(self.last)
            names.append(self.last)
        for name in names:  # refuse before touching anything: a file where a folder goes
            src, dst = self.staging / name, self.out / name
            if dst.exists() and dst.is_dir() != src.is_dir():
                from adaptive_slam.errors import OutputError

                kind = "a directory" if dst.is_dir() else "a file"
                raise OutputError(f"output {dst}: is {kind}; cannot replace it with the new one")
        old = list(dict.fromkeys([self.last, MANIFEST, *names, *self._previous()]))
        backup = self._make_temp_dir("previous")
        moved_aside: list[str] = []
        moved_in: list[str] = []
        try:
            for name in old:  # the previous set's metrics.json goes first
                if os.path.lexists(self.out / name):
                    os.replace(self.out / name, backup / name)
                    moved_aside.append(name)
            for name in names:
                if name == names[-1]:  # the manifest of the new set, before its last file
                    with atomic_open(self.out / MANIFEST) as handle:
                        json.dump(names, handle)
                os.replace(self.staging / name, self.out / name)
                moved_in.append(name)
        except OSError as exc:
            for name in reversed(moved_in):
                with contextlib.suppress(OSError):
                    os.replace(self.out / name, self.staging / name)
            with contextlib.suppress(OSError):
                os.unlink(self.out / MANIFEST)  # the new set's; the previous one comes back
            for name in reversed(moved_aside):
                with contextlib.suppress(OSError):
                    os.replace(backup / name, self.out / name)
            raise _output_error(Path(exc.filename or self.out), exc) from None
        finally:
            shutil.rmtree(backup, ignore_errors=True)
        self.committed = True
        return {name: self.out / name for name in names}
