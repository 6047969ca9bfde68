"""Files in and out: atomic writes, output checks, text reads, JSON, digests.

Every output of pilotdyn is written through :func:`atomic_path` (one file) or
:func:`atomic_paths` (a set of files that belong together, e.g. ``pilotdyn model``'s
SUBJECT.toml, figure and OpenSim model, or ``pilotdyn validate``'s folder): each file is
first written under a uniquely named hidden staging folder beside its target
(``.NAME.XXXXXXXX.tmp/NAME``, so the file keeps its name and suffix), and only once every
file is complete are they renamed onto their targets. A failure, Ctrl-C, SIGTERM or SIGHUP
before that removes the staging folder and leaves the earlier files exactly as they were.
The renames of a set are done with the signals blocked; if one of them fails, those already
done are undone from hard-linked backups, so a set is replaced whole or not at all.

:func:`check_outputs` is what every command calls before any work: it refuses an empty
path, a path that is a folder, a path in a missing or read-only folder, two outputs that are
the same file, and an output that is one of the command's inputs (same file by
:func:`os.path.samefile`, or the same resolved path).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import re
import shutil
import signal
import tempfile
import tomllib
from pathlib import Path

from ..errors import ExperimentFileError, OutputError

__all__ = ["atomic_path", "atomic_paths", "check_outputs", "check_output_folder", "read_text", "read_toml",
           "write_json", "sha256_of", "write_failure"]

#: errno values that mean "the destination cannot take the file" (reported, never a traceback).
_WRITE_ERRNOS = {errno.ENOSPC: "no space left on the device", errno.EFBIG: "file size limit exceeded",
                 errno.EDQUOT: "disk quota exceeded", errno.EROFS: "read-only file system",
                 errno.EACCES: "permission denied", errno.EPERM: "operation not permitted",
                 errno.EISDIR: "is a folder", errno.ENOENT: "no such folder", errno.ENOTDIR: "not a folder",
                 errno.EIO: "input/output error"}
_HDF5_ERRNO = re.compile(r"errno = (\d+)")
_SIGNALS = tuple(s for s in (signal.SIGINT, getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None))
                 if s is not None)


def write_failure(exc: BaseException) -> str | None:
    """The cause of a failed write, as a few words, or None if ``exc`` is not an I/O failure.

    Parameters
    ----------
    exc : BaseException
        An :class:`OSError`, or the ``RuntimeError``/``OSError`` h5py raises with the C
        library's ``errno = N`` in its message.

    Returns
    -------
    str or None
        E.g. ``"no space left on the device (errno 28)"``.
    """
    code = None
    if isinstance(exc, OSError) and exc.errno is not None:
        code = exc.errno
    elif isinstance(exc, (RuntimeError, OSError)):
        m = _HDF5_ERRNO.search(str(exc))
        if m:
            code = int(m.group(1))
    if code is None:
        if isinstance(exc, OSError):
            return str(exc)
        return None
    return f"{_WRITE_ERRNOS.get(code, os.strerror(code))} (errno {code})"


def check_outputs(outputs: dict, inputs=(), folders: dict | None = None) -> None:
    """Refuse, before any work, outputs that cannot be written or would destroy an input.

    Parameters
    ----------
    outputs : dict of str to path or None
        Option name (e.g. ``"-o"``, ``"--png"``) to the file it names; None entries (options
        not given) are skipped.
    inputs : iterable of path
        The files the command reads (those that do not exist are ignored here: the reader
        reports them).
    folders : dict of str to path, optional
        Option name to an output *folder* (``validate -o DIR``): it may exist (as a folder)
        or not (its parent must then exist); the files of ``outputs`` may lie inside it.

    Raises
    ------
    OutputError
        Naming the option and the path: empty, a folder, in a missing or read-only folder,
        the same file as an input or as another output.
    """
    inputs = [Path(p) for p in inputs if p is not None and str(p) != ""]
    folders = {k: v for k, v in (folders or {}).items() if v is not None}
    pending = {Path(v).resolve() for v in folders.values()}
    for option, folder in folders.items():
        folder = Path(folder)
        if str(folder) == "":
            raise OutputError(f"{option}: the output folder name is empty")
        if folder.exists() and not folder.is_dir():
            raise OutputError(f"{option} {folder}: exists and is not a folder")
        _check_writable_folder(option, folder if folder.exists() else _parent(folder), pending)
        for inp in inputs:
            if _same(folder, inp):
                raise OutputError(f"{option} {folder}: is one of the command's inputs; refusing to replace it")
    seen = {}
    for option, path in outputs.items():
        if path is None:
            continue
        if str(path) == "":
            raise OutputError(f"{option}: the output file name is empty")
        path = Path(path)
        if path.is_dir() or str(path).endswith(os.sep):
            raise OutputError(f"{option} {path}: is a folder; give a file name")
        _check_writable_folder(option, _parent(path), pending)
        for inp in inputs:
            if _same(path, inp):
                raise OutputError(f"{option} {path}: is one of the command's inputs ({inp}); refusing to "
                                  f"overwrite it (give another output name)")
        key = path.resolve()
        if key in seen:
            raise OutputError(f"{seen[key]} and {option} name the same file {path}")
        seen[key] = option


def check_output_folder(option: str, folder) -> None:
    """:func:`check_outputs` for one output folder alone.

    Parameters
    ----------
    option : str
        How the message names it, e.g. ``"-o"``.
    folder : str or os.PathLike
        The output folder: an existing folder, or a path whose parent exists.

    Raises
    ------
    OutputError
        As :func:`check_outputs`.
    """
    check_outputs({}, (), {option: folder})


def _parent(path: Path) -> Path:
    return path.parent if str(path.parent) else Path(".")


def _check_writable_folder(option: str, folder: Path, pending: set) -> None:
    if folder.resolve() in pending and not folder.exists():
        folder = _parent(folder)  # an output folder the command will create: its parent must be writable
    if not folder.is_dir():
        raise OutputError(f"{option}: the output folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputError(f"{option}: the output folder {folder} is not writable (permission denied)")


def _same(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return a.resolve() == b.resolve()


@contextlib.contextmanager
def _signals_blocked():
    """Block SIGINT, SIGTERM and SIGHUP around the renames of a set (main thread only)."""
    try:
        old = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS)
    except (AttributeError, ValueError, OSError):  # not on this platform / thread
        yield
        return
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _backup(target: Path, stage: Path) -> Path | None:
    """A copy of an existing target in the staging folder (hard link if possible), or None."""
    if not target.exists():
        return None
    backup = stage / (".backup-" + target.name)
    try:
        os.link(target, backup)
    except OSError:
        shutil.copy2(target, backup)
    return backup


@contextlib.contextmanager
def atomic_paths(paths, remove=()):
    """Yield one staging path per target; move them all onto their targets on success.

    Parameters
    ----------
    paths : sequence of str or os.PathLike
        The files to write; their folders must exist. The body must create every yielded
        path.
    remove : sequence of str or os.PathLike
        Files that are part of the set but not of this output (e.g. ``validate``'s Bode plot
        after a diverged re-simulation): removed together with the renames, restored if
        the set is not committed.

    Yields
    ------
    tuple of pathlib.Path
        Staging paths, in the order of ``paths``, with the targets' names and suffixes.

    Raises
    ------
    OutputError
        If a folder is missing, a staging file cannot be written (disk full, file size
        limit, permissions) or the body did not create a staging file; the targets are
        then left as they were and the staging folders removed.
    """
    targets = [Path(p) for p in paths]
    removals = [Path(p) for p in remove]
    if len({t.resolve() for t in targets + removals}) != len(targets) + len(removals):
        raise OutputError("two outputs name the same file: " + ", ".join(map(str, targets + removals)))
    stages: dict = {}
    try:
        for t in targets + removals:
            folder = _parent(t)
            key = folder.resolve()
            if key in stages:
                continue
            if not folder.is_dir():
                raise OutputError(f"{t}: the output folder {folder} does not exist")
            try:
                stages[key] = Path(tempfile.mkdtemp(prefix=f".{t.name}.", suffix=".tmp", dir=folder))
            except OSError as exc:
                raise OutputError(f"{t}: cannot write ({write_failure(exc)})") from None
        staged = tuple(stages[_parent(t).resolve()] / t.name for t in targets)
        try:
            yield staged
        except BaseException as exc:
            reason = write_failure(exc)
            if reason is None:
                raise
            name = getattr(exc, "filename", None)
            where = next((str(t) for t, s in zip(targets, staged) if name and Path(name).name == s.name),
                         ", ".join(map(str, targets)))
            raise OutputError(f"{where}: cannot write ({reason})") from None
        for t, s in zip(targets, staged):
            if not s.exists():
                raise OutputError(f"{t}: was not written")
        _commit(targets, staged, removals, stages)
    finally:
        for stage in stages.values():
            shutil.rmtree(stage, ignore_errors=True)


def _commit(targets, staged, removals, stages) -> None:
    done = []  # (target, backup or None, replaced: bool)
    with _signals_blocked():
        try:
            for t, s in zip(targets, staged):
                backup = _backup(t, stages[_parent(t).resolve()]) if len(targets) + len(removals) > 1 else None
                os.replace(s, t)
                done.append((t, backup))
            for t in removals:
                if t.exists():
                    backup = _backup(t, stages[_parent(t).resolve()])
                    t.unlink()
                    done.append((t, backup))
        except BaseException as exc:
            for t, backup in reversed(done):
                with contextlib.suppress(OSError):
                    if backup is not None:
                        os.replace(backup, t)
                    else:
                        t.unlink()
            reason = write_failure(exc)
            if reason is None:
                raise
            raise OutputError(f"{', '.join(map(str, targets))}: cannot write ({reason}); "
                              f"the earlier files are unchanged") from None


@contextlib.contextmanager
def atomic_path(path):
    """Yield a staging path for ``path``; rename it onto ``path`` only on success.

    Parameters
    ----------
    path : str or os.PathLike
        The file to write; its folder must exist.

    Yields
    ------
    pathlib.Path
        Where to write (same name and suffix, in a hidden staging folder beside ``path``).

    Raises
    ------
    OutputError
        As :func:`atomic_paths`.
    """
    with atomic_paths([path]) as (tmp,):
        yield tmp


def sha256_of(path) -> str:
    """Hex SHA-256 digest of a file's bytes.

    Parameters
    ----------
    path : str or os.PathLike
        The file.

    Returns
    -------
    str
        64 hexadecimal digits.

    Raises
    ------
    ExperimentFileError
        If the file cannot be read.
    """
    h = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    except OSError as exc:
        raise ExperimentFileError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    return h.hexdigest()


def read_text(path, what: str, error=ExperimentFileError, encoding: str = "utf-8") -> str:
    """The text of a file, or ``error`` with one sentence naming ``what`` (e.g. "CSV file 'x'").

    Parameters
    ----------
    path : str or os.PathLike
        The file to read.
    what : str
        How the message names the file, e.g. ``"scenario 'run.toml'"``.
    error : type
        Exception class raised on failure (a :class:`~pilotdyn.errors.PilotdynError`
        subclass).
    encoding : str
        Text encoding of the file.

    Returns
    -------
    str

    Raises
    ------
    error
        If the file cannot be read or is not valid text in ``encoding``.
    """
    try:
        return Path(path).read_text(encoding=encoding)
    except OSError as exc:
        raise error(f"{what} cannot be read ({exc.strerror or exc}).") from None
    except UnicodeDecodeError:
        hint = ""
        with contextlib.suppress(OSError):
            with open(path, "rb") as f:
                if f.read(8) == b"\x89HDF\r\n\x1a\n":
                    hint = " (it is an HDF5 file)"
        raise error(f"{what} is not UTF-8 text{hint}.") from None


def read_toml(path, what: str, error=ExperimentFileError) -> dict:
    """A TOML file's tables, or ``error`` with one sentence naming ``what``.

    Parameters
    ----------
    path : str or os.PathLike
        The file to read (UTF-8).
    what : str
        How the message names the file, e.g. ``"metadata 'meta.toml'"``.
    error : type
        Exception class raised on failure (a :class:`~pilotdyn.errors.PilotdynError`
        subclass).

    Returns
    -------
    dict
        The parsed document.

    Raises
    ------
    error
        If the file cannot be read, is not UTF-8 text (:func:`read_text`) or is not valid
        TOML (the parser's message, with its line and column).
    """
    text = read_text(path, what, error)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{what} is not valid TOML ({exc}).") from None


def write_json(path, obj) -> None:
    """Write ``obj`` as indented JSON, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        The JSON file; its folder must exist. Replaced only once fully written
        (:func:`atomic_path`).
    obj : object
        JSON-serialisable (plain dicts, lists, str, numbers, bool, None).

    Raises
    ------
    OutputError
        If the output folder does not exist or the file cannot be written.
    """
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2) + "\n", encoding="utf-8")
