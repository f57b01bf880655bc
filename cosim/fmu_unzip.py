"""An FMU's unzipped folder, kept in the bench's cache for the next instance of the same file.

``FmuBlock`` used to unzip its FMU into a new temporary folder at every initialisation and remove it at terminate:
GripperPlant.fmu's 44 files took 13 ms to extract and 2-3 ms to remove, and the slave module was compiled from source
each time (its ``__pycache__`` went with the folder), about a twentieth of a CAN scene's whole run and most of a
sweep sample's FMU overhead. FMI 2.0 lets an importer unzip an FMU once and instantiate it many times. Here the
file's content names its folder (``fmu-unzipped/<stem>-<digest>`` in ``plant_models.jit.cache_root()``), so the
next instance of the same file, in this process or another, finds it unzipped; an edited or rebuilt FMU is another
folder. A folder is unzipped beside its final name and renamed into place, so no process sees a half-unzipped one,
and it counts as unzipped only while every member the archive lists is there at its size (the record, written
last). The :data:`KEEP_UNZIPPED` most recently used folders are kept. Where the cache cannot be written, a temporary
folder as before, which the caller removes.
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

KEEP_UNZIPPED = 8
"""Unzipped FMUs the cache keeps, the most recently used first (GripperPlant.fmu unzipped: about 1 MB)."""

RECORD = ".hcm-unzipped.json"
"""In each kept folder: the archive's members, each with its size in bytes; written last, touched at each use."""

_OWN = re.compile(r"[A-Za-z0-9_.+-]+-[0-9a-f]{16}")    # a folder this module named
_PARTIAL = ".unzip-"                                    # a folder being unzipped (or left by a killed process)
PARTIAL_AGE_S = 3600.0
"""A partial folder older than this (s) was left by a process that was stopped while unzipping: it is removed."""


def cache_folder():
    from plant_models.jit import cache_root

    return Path(cache_root()) / "fmu-unzipped"


def unzipped(path):
    """``(folder, temporary)``: the FMU file ``path`` unzipped. ``temporary``: the folder is the caller's to remove
    (the cache could not be written); otherwise it is the cache's, shared, and must be left as it is."""
    path = Path(path)
    root = cache_folder()
    folder = root / f"{_stem(path)}-{hashlib.sha256(path.read_bytes()).hexdigest()[:16]}"
    if _complete(folder):
        _touch(folder)
        return folder, False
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
        _prune(root, folder)
        return folder, False
    except OSError:
        temporary = tempfile.mkdtemp(prefix="cosim_fmu_")
        try:
            _extract(path, temporary)
        except BaseException:
            shutil.rmtree(temporary, ignore_errors=True)
            raise
        return Path(temporary), True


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
    try:
        members = json.loads((folder / RECORD).read_text())["members"]
        return all(os.stat(folder / name).st_size == size for name, size in members)
    except (OSError, ValueError, KeyError, TypeError):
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
        shutil.rmtree(e, ignore_errors=True)
