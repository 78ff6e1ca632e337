"""Writing outputs without ever harming an input: the one home of lbds's file-safety rules.

Every command that writes a file keeps three promises (as rosbag2, ``mcap recover`` and SQLite do):

1. **No output is an input.** :func:`refuse_inputs` compares files by identity (device and
   inode), so a symlink, a hard link or ``./x`` for ``x`` counts as the same file; an input that
   is a folder (a ROS 2 bag, an ASL folder) counts as every file inside it.
2. **Either the old file or the new one, never half of one.** :func:`atomic_output` hands out a
   temporary path in the output's folder and renames it over the output only when the block ends
   without an exception; on any failure (or a signal that ends the block with an exception) the
   temporary file is removed and an existing output is left as it was.
3. **One line on failure.** :func:`os_error` turns an ``OSError`` into an :class:`OutputError`
   that names the path and says what to do ("no space left on …", "cannot write …").
"""

import contextlib
import errno
import os
import secrets
from collections.abc import Iterable, Iterator
from pathlib import Path

from lbds.schemas.errors import OutputError


def file_identity(path: str | os.PathLike[str]) -> tuple[int, int] | None:
    """``(device, inode)`` of an existing file (symlinks followed), or None when there is none."""
    try:
        status = os.stat(path)
    except OSError:
        return None
    return status.st_dev, status.st_ino


def refuse_inputs(
    output: str | os.PathLike[str],
    inputs: Iterable[str | os.PathLike[str] | None],
    *,
    label: str | None = None,
) -> None:
    """Raise when ``output`` is (by identity, or by path where it does not exist yet) an input,
    or a file inside an input that is a folder.

    Args:
        label: a word naming the output in messages, put before its path (``"report"``).

    Raises:
        OutputError: naming the output and the input it would destroy.
    """
    out_id = file_identity(output)
    out_path = Path(os.path.abspath(output))
    for source in inputs:
        if source is None:
            continue
        same = (out_id is not None and out_id == file_identity(source)) or (
            out_path == Path(os.path.abspath(source))
        )
        inside = None if same or out_id is None else _file_in_folder(out_id, Path(source))
        if same or inside is not None:
            what = source if inside is None else f"{inside} (in the input {source})"
            raise OutputError(
                f"{_named(output, label)}: that is the input {what}; write the output to another "
                "file"
            )


def _file_in_folder(identity: tuple[int, int], folder: Path) -> Path | None:
    """The file inside ``folder`` (at any depth, symlinks followed) that has ``identity``, or
    None (also when ``folder`` is not a folder). Every file is looked at: give it only a folder
    known to be an input (a bag, an ASL folder), whose files are read anyway."""
    if not folder.is_dir():
        return None
    seen: set[tuple[int, int] | None] = set()
    for root, folders, files in os.walk(folder, followlinks=True):
        here = file_identity(root)
        if here in seen:  # a symlink loop
            folders.clear()
            continue
        seen.add(here)
        for name in files:
            if file_identity(os.path.join(root, name)) == identity:
                return Path(root, name)
    return None


def _named(path: str | os.PathLike[str], label: str | None) -> str:
    """``path``, after ``label`` when there is one: the thing an output's message begins with."""
    return f"{label} {path}" if label else str(path)


def os_error(err: OSError, path: str | os.PathLike[str]) -> OutputError:
    """The one-line :class:`OutputError` for an ``OSError`` met while writing ``path``."""
    if err.errno in (errno.ENOSPC, errno.EDQUOT):
        return OutputError(f"no space left on {path}; free some space or write elsewhere")
    if err.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return OutputError(
            f"cannot write {path}: {err.strerror or 'permission denied'}; choose another folder"
        )
    if err.errno == errno.ENOENT:
        return OutputError(f"cannot write {path}: its folder does not exist; create it first")
    if err.errno == errno.EISDIR:
        return OutputError(f"cannot write {path}: it is a folder; give a file name")
    return OutputError(f"cannot write {path}: {err.strerror or err}")


def temporary_path(path: str | os.PathLike[str]) -> Path:
    """A new, empty, hidden file beside ``path`` (same folder, so a rename is atomic).

    Raises:
        OutputError: the folder cannot be written.
    """
    return new_temporary(path, made=[])


def new_temporary(path: str | os.PathLike[str], *, made: list[Path]) -> Path:
    """:func:`temporary_path`, its name put in ``made`` before the file exists: a signal at any
    moment leaves no file that removing every path of ``made`` would miss.

    Raises:
        OutputError: the folder cannot be written.
    """
    target = Path(path)
    while True:
        name = target.with_name(f".{target.name}.{secrets.token_hex(8)}.partial")
        made.append(name)
        try:  # the mode as any new file's (umask applied), which the rename keeps
            os.close(os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:  # another file's name: not ours to remove
            made.remove(name)
            continue
        except OSError as err:
            made.remove(name)
            raise os_error(err, target) from err
        return name


def remove_all(paths: Iterable[Path]) -> None:
    """Remove the temporary files of :func:`new_temporary` (those not there are skipped)."""
    for path in paths:
        path.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_output(
    path: str | os.PathLike[str],
    *,
    inputs: Iterable[str | os.PathLike[str] | None] = (),
    label: str | None = None,
) -> Iterator[Path]:
    """Write a file all at once: yields a temporary path, renamed to ``path`` on success.

    Args:
        path: the output.
        inputs: files the output must not be (:func:`refuse_inputs`).
        label: a word naming the output in messages, put before its path (``"report"``).

    Raises:
        OutputError: the output is an input, or it cannot be written (disk full, no permission);
            the temporary file is removed and an existing ``path`` is untouched.
    """
    target = Path(path)
    refuse_inputs(target, inputs, label=label)
    if target.is_dir():
        raise OutputError(f"{_named(target, label)}: is a folder; give a file name")
    made: list[Path] = []
    try:
        temporary = new_temporary(target, made=made)
        yield temporary
        os.replace(temporary, target)
    except OSError as err:
        remove_all(made)
        raise os_error(err, target) from err
    except BaseException:
        remove_all(made)
        raise


def write_text(
    path: str | os.PathLike[str],
    text: str,
    *,
    inputs: Iterable[str | os.PathLike[str] | None] = (),
    label: str | None = None,
) -> None:
    """Write a text file atomically (:func:`atomic_output`)."""
    with atomic_output(path, inputs=inputs, label=label) as temporary:
        temporary.write_text(text)


def create_folder(path: str | os.PathLike[str], *, label: str | None = None) -> Path:
    """Make an output folder (and its parents), or say in one line why it cannot be made."""
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{_named(folder, label)}: exists and is not a folder; give a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise os_error(err, folder) from err
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputError(f"cannot write {folder}: permission denied; choose another folder")
    return folder
