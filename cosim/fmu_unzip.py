"""An FMU's unzipped folder, kept in the bench's cache for the next instance of the same file.

``FmuBlock`` used to unzip its FMU into a new temporary folder at every initialisation and remove it at terminate:
GripperPlant.fmu's 44 files took 13 ms to extract and 2-3 ms to remove, and the slave module was compiled from source
each time (its ``__pycache__`` went with the folder), about a twentieth of a CAN scene's whole run and most of a
sweep sample's FMU overhead. FMI 2.0 lets an importer unzip an FMU once and instantiate it many times. Here the
file's content names its folder (``fmu-unzipped/<stem>-<digest>`` in ``plant_models.jit.cache_root()``), so the
next instance of the same file, in this process or another, finds it unzipped; an edited or rebuilt FMU is another
folder. A folder is unzipped beside its final name and renamed into place, so no process sees a half-unzipped one,
and it counts as unzipped only while every member the archive lists is there at its size (the record, written
last). The :data:`KEEP_UNZIPPED` most recently used folders are kept, and never one an instance is using: each
instance holds a shared lock on its folder's record until :meth:`Unzipped.release` (``fcntl.flock``; where there is
no ``fcntl``, as on Windows, the keeping policy alone). Where the cache cannot be written, a temporary folder as
before, removed at release.
"""

import hashlib
import json
import os
import re
import shutil
import tempfile
import time
import zipfile
from pathlib import Path

try:
    import fcntl
except ImportError:                                     # Windows: no leases
    fcntl = None

KEEP_UNZIPPED = 8
"""Unzipped FMUs the cache keeps, the most recently used first (GripperPlant.fmu unzipped: about 1 MB)."""

RECORD = ".hcm-unzipped.json"
"""In each kept folder: the archive's members, each with its size in bytes; written last, touched at each use."""

_OWN = re.compile(r"[A-Za-z0-9_.+-]+-[0-9a-f]{16}")    # a folder this module named
_PARTIAL = ".unzip-"                                    # a folder being unzipped (or left by a killed process)
PARTIAL_AGE_S = 3600.0
"""A partial folder older than this (s) was left by a process that was stopped while unzipping: it is removed."""


class Unzipped:
    """An FMU's folder while an instance uses it: ``folder`` (a Path), ``temporary`` (the cache could not be
    written: the folder is removed at :meth:`release`; otherwise it is the cache's, shared, and left as it is)."""

    def __init__(self, folder, temporary, lease=None):
        self.folder, self.temporary, self._lease = Path(folder), temporary, lease

    def release(self):
        """The instance is done with the folder (the second call does nothing)."""
        if self._lease is not None:
            self._lease.close()                          # closing the file gives its lock back
            self._lease = None
        if self.temporary and self.folder.exists():
            shutil.rmtree(self.folder, ignore_errors=True)


def cache_folder():
    from plant_models.jit import cache_root

    return Path(cache_root()) / "fmu-unzipped"


def unzipped(path):
    """:class:`Unzipped`: the FMU file ``path`` unzipped, the folder leased to the caller until it releases it."""
    path = Path(path)
    root = cache_folder()
    folder = root / f"{_stem(path)}-{hashlib.sha256(path.read_bytes()).hexdigest()[:16]}"
    lease = _lease(folder)
    if lease is not None:
        _touch(folder)
        return Unzipped(folder, False, lease)
    try:
        root.mkdir(parents=True, exist_ok=True)
        partial = Path(tempfile.mkdtemp(prefix=_PARTIAL, dir=root))
        try:
            _extract(path, partial)
            if folder.exists() and not _complete(folder):      # damaged: unzipped again
                shutil.rmtree(folder)
            os.rename(partial, folder)
        except OSError:
            if not _complete(folder):                        # another process did not put it there either
                raise
        finally:                                             # gone already once renamed into place
            shutil.rmtree(partial, ignore_errors=True)
        lease = _lease(folder)
        if lease is None:                                    # pruned by another process at once: unzip here
            raise OSError(f"{folder} went as it was unzipped")
        _prune(root, folder)
        return Unzipped(folder, False, lease)
    except OSError:
        temporary = tempfile.mkdtemp(prefix="cosim_fmu_")
        try:
            _extract(path, temporary)
        except BaseException:
            shutil.rmtree(temporary, ignore_errors=True)
            raise
        return Unzipped(temporary, True)


def _lease(folder):
    """The record of a complete ``folder``, open with a shared lock (or open only, without ``fcntl``), or None
    when the folder is not complete. The lock comes first: a folder checked after it cannot be pruned meanwhile."""
    try:
        record = open(folder / RECORD, "rb")
    except OSError:
        return None
    try:
        if fcntl is not None:
            fcntl.flock(record.fileno(), fcntl.LOCK_SH)
        if _complete(folder):
            return record
    except OSError:
        pass
    record.close()
    return None


def _stem(path):
    """The FMU's file name without ``.fmu``, in the characters a kept folder's name allows."""
    return re.sub(r"[^A-Za-z0-9_.+-]", "_", path.stem)[:64] or "fmu"


def _extract(path, into):
    """Unzip ``path`` into ``into`` with fmpy's extract (which refuses backslashes, drive letters and absolute names;
    zipfile drops ``..``), then write the record of its members."""
    from fmpy import extract

    extract(str(path), str(into))
    with zipfile.ZipFile(path) as z:
        members = [[m.filename, m.file_size] for m in z.infolist() if not m.is_dir()]
    (Path(into) / RECORD).write_text(json.dumps({"members": members}))


def _complete(folder):
    """Whether ``folder`` holds every member its record lists, each at its size."""
    from plant_models.native import read_record

    record = read_record(folder / RECORD, "members")
    try:
        return record is not None and all(os.stat(folder / name).st_size == size for name, size in record["members"])
    except (OSError, ValueError, TypeError):        # a member gone, or a record of another form
        return False


def _touch(folder):
    try:
        os.utime(folder / RECORD)
    except OSError:
        pass


def _prune(root, current):
    """Remove the kept folders beyond the :data:`KEEP_UNZIPPED` most recently used (``current`` stays), and partial
    ones older than :data:`PARTIAL_AGE_S`; nothing else in ``root``."""
    from plant_models.jit import beyond_most_recent

    try:
        entries = list(root.iterdir())
    except OSError:
        return
    kept = {e: [e / RECORD] for e in entries if _OWN.fullmatch(e.name) and (e / RECORD).is_file()}
    try:
        old = beyond_most_recent(kept, current, keep=KEEP_UNZIPPED)
    except OSError:                         # one went meanwhile (another process pruned): next time
        old = []
    stale = time.time() - PARTIAL_AGE_S
    for e in entries:
        try:
            if e.name.startswith(_PARTIAL) and e.is_dir() and e.stat().st_mtime < stale:
                old.append(e)
        except OSError:
            pass
    for e in old:
        _remove_unused(e)


def _remove_unused(folder):
    """Remove a kept or partial ``folder`` unless an instance holds its record's lock."""
    try:
        record = open(folder / RECORD, "rb")
    except OSError:                                      # a partial folder, or one without its record
        shutil.rmtree(folder, ignore_errors=True)
        return
    with record:
        if fcntl is not None:
            try:
                fcntl.flock(record.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:                              # in use: kept until a later prune
                return
        shutil.rmtree(folder, ignore_errors=True)
