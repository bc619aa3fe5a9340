"""What makes a folder pgjax wrote trustworthy to read back: plain names that stay inside
it, no symbolic links, checksum manifests, and one writer at a time.

- ``plain_name`` is the only way a name read from a file (``policy.json``'s files, the
  ``.replaced`` marker) becomes a path: one component, never ``..``, an absolute path or
  a separator, so nothing a folder holds can point outside it.
- ``no_links`` refuses a symbolic link anywhere pgjax reads or writes in a folder (pgjax
  never writes one), so no open, write or delete inside the folder lands elsewhere.
- ``write_manifest`` records the SHA-256 and size of every file of a folder (a checkpoint
  step, a saved policy) in ``pgjax-manifest.json``, written last and atomically;
  ``verify_manifest`` checks them before the files are used and names the first file that
  differs. A folder without its manifest was cut off before it was complete.
- ``FolderLock`` is an exclusive ``fcntl.flock`` on ``.pgjax-lock``: held for a whole run,
  released when the holder exits or dies (the kernel drops it), so a second writer is
  refused at once, even one started at the same instant.

The checksums detect damage (a flipped bit, a cut-off copy, an edited file); they are not
signatures: someone who can rewrite the files can rewrite the manifest too.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import stat
from collections.abc import Iterable
from pathlib import Path
from typing import Any

MANIFEST = "pgjax-manifest.json"
MANIFEST_FORMAT = 1
LOCK_FILE = ".pgjax-lock"


class IntegrityError(ValueError):
    """A file of a folder pgjax wrote does not match what was recorded when it was
    written (or a folder holds what pgjax never writes: a link, a path outside it)."""


def plain_name(value: Any, what: str) -> str:
    """``value`` if it is a plain file or folder name (one path component, not ``.`` or
    ``..``, no separator, no NUL).

    Args:
        value: the name as read from a file.
        what: where it was read, for the message (``"policy.json's files.greedy"``).

    Raises:
        IntegrityError: naming ``what`` and the value.
    """
    seps = {s for s in (os.sep, os.altsep, "/", "\\", ":") if s}  # ":": C:x on Windows
    if not isinstance(value, str) or value in ("", ".", "..") or "\0" in value \
            or any(s in value for s in seps):
        raise IntegrityError(f"{what}={value!r} is not allowed: a plain file name inside "
                             "the folder (no path separators, no '..')")
    return value


def no_links(root: Path, names: Iterable[str] | None = None,
             shallow: Iterable[str] = ()) -> None:
    """Refuse a symbolic link at ``root``, among its entries ``names`` (all of them when
    ``None``) or anywhere below those that are folders; the entries ``shallow`` are checked
    themselves only (a folder another tool writes links into, such as W&B's).

    Raises:
        IntegrityError: naming the link.
    """
    root = Path(root)
    if root.is_symlink():
        raise IntegrityError(f"{str(root)!r} is a symbolic link; pgjax writes none, so it "
                             "does not follow one: use the real folder")
    if not root.is_dir():
        return
    for entry in (root / n for n in shallow):
        if entry.is_symlink():
            raise IntegrityError(f"{str(entry)!r} is a symbolic link; a pgjax folder holds "
                                 "none, so it is not followed: remove it")
    entries = [root / n for n in names] if names is not None else list(root.iterdir())
    for entry in entries:
        if entry.is_symlink():
            raise IntegrityError(f"{str(entry)!r} is a symbolic link; a pgjax folder holds "
                                 "none, so it is not followed: remove it")
        if entry.is_dir():
            for top, dirs, files in os.walk(entry, followlinks=False):
                for name in (*dirs, *files):
                    if os.path.islink(os.path.join(top, name)):
                        raise IntegrityError(
                            f"{os.path.join(top, name)!r} is a symbolic link; a pgjax "
                            "folder holds none, so it is not followed: remove it")


def file_digest(path: Path) -> str:
    """The SHA-256 of the regular file ``path`` (opened without following a link)."""
    h = hashlib.sha256()
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0))
    if not stat.S_ISREG(os.fstat(fd).st_mode):  # a FIFO or a device would block or lie
        os.close(fd)
        raise IntegrityError(f"{str(path)!r} is not a regular file")
    with os.fdopen(fd, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _files_below(folder: Path) -> list[str]:
    out = []
    for top, dirs, files in os.walk(folder, followlinks=False):
        dirs.sort()
        for name in sorted(files):
            rel = os.path.relpath(os.path.join(top, name), folder)
            if rel != MANIFEST:
                out.append(rel.replace(os.sep, "/"))
    return out


def write_manifest(folder: Path, extra: dict[str, Any] | None = None) -> Path:
    """Record the size and SHA-256 of every file below ``folder`` in its
    ``pgjax-manifest.json`` (written last, atomically).

    Args:
        folder: a complete folder (a checkpoint step, a saved policy).
        extra: more to record (JSON-serialisable).

    Returns:
        The manifest's path.
    """
    from pgjax.writers import write_json

    folder = Path(folder)
    files = {rel: {"bytes": (folder / rel).stat().st_size, "sha256": file_digest(folder / rel)}
             for rel in _files_below(folder)}
    write_json(folder / MANIFEST, {"format": MANIFEST_FORMAT, "files": files, **(extra or {})})
    return folder / MANIFEST


def has_manifest(folder: Path) -> bool:
    """Whether ``folder`` holds a manifest (a regular file, not a link)."""
    file = Path(folder) / MANIFEST
    return file.is_file() and not file.is_symlink()


def verify_manifest(folder: Path, strict: bool = True) -> dict[str, Any]:
    """Check every file below ``folder`` against its manifest.

    Args:
        folder: the folder.
        strict: refuse files the manifest does not record (a checkpoint); ``False``
            tolerates them (a saved policy's folder, where ``pgjax eval`` writes its
            ``eval.json``): they are never read as part of it.

    Returns:
        The manifest.

    Raises:
        IntegrityError: no (readable) manifest, a link, a file missing, added (when
            ``strict``), of another size or with another checksum, naming the file.
    """
    folder = Path(folder)
    no_links(folder)
    if not has_manifest(folder):
        raise IntegrityError(f"{str(folder)!r} has no {MANIFEST}: it was not written to the "
                             "end (or it was made by hand)")
    try:
        manifest = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
        recorded = manifest["files"]
        if manifest.get("format") != MANIFEST_FORMAT or not isinstance(recorded, dict):
            raise ValueError(f"format {manifest.get('format')!r}")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise IntegrityError(f"{str(folder / MANIFEST)!r} cannot be read: {exc}") from exc
    present = set(_files_below(folder))
    for rel in sorted(set(recorded) | present):
        file = folder / rel
        if rel not in present:
            raise IntegrityError(f"{str(file)!r} is missing (its manifest records it)")
        if rel not in recorded:
            if not strict:
                continue
            raise IntegrityError(f"{str(file)!r} was not written with this folder (its "
                                 "manifest does not record it)")
        entry = recorded[rel]
        size = file.stat().st_size
        if not isinstance(entry, dict) or size != entry.get("bytes"):
            raise IntegrityError(f"{str(file)!r} has {size} bytes, its manifest records "
                                 f"{entry.get('bytes') if isinstance(entry, dict) else entry}"
                                 ": it was cut off or changed")
        if file_digest(file) != entry.get("sha256"):
            raise IntegrityError(f"{str(file)!r} does not match its checksum in "
                                 f"{MANIFEST}: it was damaged or changed after it was "
                                 "written")
    return dict(manifest)


def _lock_now(fd: int) -> None:
    """An exclusive lock on the open file ``fd``, or ``OSError`` (EWOULDBLOCK) at once."""
    try:
        import fcntl
    except ImportError:  # Windows: a byte-range lock of the first byte
        import msvcrt

        msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)  # type: ignore[attr-defined]
        return
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)


class FolderBusyError(ValueError):
    """Another run holds the folder's lock."""


class FolderLock:
    """An exclusive lock on a folder (``fcntl.flock`` of its ``.pgjax-lock``), taken at
    once or refused; ``release`` (or the holder's exit or death) frees it.

    Args:
        folder: an existing folder.
        what: how the folder was given, for the message (``"out='runs/a'"``).

    Raises:
        FolderBusyError: another process (or another run in this one) holds it.
        OSError: the lock file cannot be made (a read-only folder), naming it.
    """

    def __init__(self, folder: Path, what: str):
        self.folder = Path(folder)
        file = self.folder / LOCK_FILE
        if file.is_symlink():
            raise IntegrityError(f"{str(file)!r} is a symbolic link; remove it")
        try:
            self._fd: int | None = os.open(file, os.O_RDWR | os.O_CREAT
                                           | getattr(os, "O_NOFOLLOW", 0), 0o644)
        except OSError as exc:
            raise OSError(f"cannot write in {str(self.folder)!r}: "
                          f"{exc.strerror or exc}") from exc
        info = os.fstat(self._fd)
        if not stat.S_ISREG(info.st_mode) or info.st_nlink != 1:
            os.close(self._fd)
            self._fd = None
            raise IntegrityError(f"{str(file)!r} is not a plain file of its own (a hard link, "
                                 "a FIFO or a device); remove it")
        try:
            _lock_now(self._fd)
        except OSError as exc:
            holder = ""
            with contextlib.suppress(OSError, ValueError):
                os.lseek(self._fd, 0, os.SEEK_SET)
                holder = os.read(self._fd, 64).decode().strip()
            os.close(self._fd)
            self._fd = None
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise FolderBusyError(
                    f"{what} is in use by another run"
                    f"{f' (process {holder})' if holder.isdigit() else ''}: one run writes "
                    "a folder at a time; wait for it to end or choose another folder"
                ) from exc
            raise
        with contextlib.suppress(OSError):
            os.ftruncate(self._fd, 0)
            os.lseek(self._fd, 0, os.SEEK_SET)
            os.write(self._fd, f"{os.getpid()}\n".encode())

    def release(self) -> None:
        """Free the lock (idempotent)."""
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor drops the flock
            self._fd = None

    def __enter__(self) -> FolderLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


__all__ = ["FolderBusyError", "FolderLock", "IntegrityError", "file_digest", "has_manifest",
           "no_links", "plain_name", "verify_manifest", "write_manifest"]
