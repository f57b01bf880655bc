"""cosim.fmu_unzip: an FMU unzipped once into the bench's cache, found there by the next instance of the same file."""

import os
import time
import zipfile

import pytest

from cosim import fmu_unzip

MEMBERS = {"modelDescription.xml": "<fmiModelDescription/>", "resources/slave.py": "x = 1\n",
           "binaries/linux64/GripperPlant.so": b"\0" * 100}


@pytest.fixture
def cache(tmp_path, monkeypatch):
    folder = tmp_path / "cache" / "fmu-unzipped"
    monkeypatch.setattr(fmu_unzip, "cache_folder", lambda: folder)
    return folder


def archive(path, members=MEMBERS, extra=""):
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in members.items():
            z.writestr(name, data)
        if extra:
            z.writestr("documentation/extra.txt", extra)
    return path


def release(unzipped):
    """The folder of an instance done with it."""
    unzipped.release()
    return unzipped.folder


def test_the_next_instance_finds_the_folder_the_first_unzipped(tmp_path, cache):
    fmu = archive(tmp_path / "GripperPlant.fmu")
    first = fmu_unzip.unzipped(fmu)
    folder = first.folder
    assert not first.temporary and folder.parent == cache and folder.name.startswith("GripperPlant-")
    assert (folder / "resources" / "slave.py").read_text() == "x = 1\n"
    (folder / "resources" / "__pycache__").mkdir()                 # what an import writes there is not a member
    written = (folder / "resources" / "slave.py").stat().st_mtime_ns
    again = fmu_unzip.unzipped(fmu)
    assert again.folder == folder and not again.temporary
    assert (folder / "resources" / "slave.py").stat().st_mtime_ns == written      # not unzipped again
    assert [p.name for p in cache.iterdir()] == [folder.name]                     # no partial folder left
    first.release()
    again.release()
    again.release()
    assert (folder / "resources" / "slave.py").is_file()                         # the cache's: left for the next


def test_an_fmu_rebuilt_at_the_same_path_gets_its_own_folder(tmp_path, cache):
    fmu = archive(tmp_path / "GripperPlant.fmu")
    first = release(fmu_unzip.unzipped(fmu))
    archive(fmu, extra="rebuilt")
    second = release(fmu_unzip.unzipped(fmu))
    assert second != first and (second / "documentation" / "extra.txt").read_text() == "rebuilt"
    assert not (first / "documentation").exists()


@pytest.mark.parametrize("damage", ["deleted", "truncated", "no record"])
def test_a_damaged_folder_is_unzipped_again(tmp_path, cache, damage):
    fmu = archive(tmp_path / "GripperPlant.fmu")
    folder = release(fmu_unzip.unzipped(fmu))
    binary = folder / "binaries" / "linux64" / "GripperPlant.so"
    {"deleted": binary.unlink, "truncated": lambda: binary.write_bytes(b"\0" * 10),
     "no record": (folder / fmu_unzip.RECORD).unlink}[damage]()
    again = fmu_unzip.unzipped(fmu)
    again.release()
    assert again.folder == folder and not again.temporary and binary.read_bytes() == b"\0" * 100
    assert [p.name for p in cache.iterdir()] == [folder.name]


def test_where_the_cache_cannot_be_written_the_folder_is_temporary(tmp_path, monkeypatch):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("mine")
    monkeypatch.setattr(fmu_unzip, "cache_folder", lambda: blocker / "fmu-unzipped")
    unzipped = fmu_unzip.unzipped(archive(tmp_path / "GripperPlant.fmu"))
    try:
        assert unzipped.temporary and (unzipped.folder / "resources" / "slave.py").read_text() == "x = 1\n"
        assert blocker.read_text() == "mine"
    finally:
        unzipped.release()
    assert not unzipped.folder.exists()


def test_a_folder_another_process_put_in_place_first_is_used(tmp_path, cache, monkeypatch):
    fmu = archive(tmp_path / "GripperPlant.fmu")
    rename = os.rename

    def lost_the_race(src, dst):               # the other process renamed its complete folder into place first
        os.mkdir(dst)
        fmu_unzip._extract(fmu, dst)
        raise FileExistsError(dst)
    monkeypatch.setattr(fmu_unzip.os, "rename", lost_the_race)
    unzipped = fmu_unzip.unzipped(fmu)
    monkeypatch.setattr(fmu_unzip.os, "rename", rename)
    folder = release(unzipped)
    assert not unzipped.temporary and fmu_unzip._complete(folder)
    assert [p.name for p in cache.iterdir()] == [folder.name]      # this process's partial folder is gone


def test_the_cache_keeps_the_most_recently_used_and_nothing_it_did_not_write_goes(tmp_path, cache, monkeypatch):
    monkeypatch.setattr(fmu_unzip, "KEEP_UNZIPPED", 3)
    cache.mkdir(parents=True)
    (cache / "notes.txt").write_text("mine")
    (cache / "mine-0123456789abcdef").mkdir()                       # named like a kept folder, but no record
    stale, fresh = cache / ".unzip-stale", cache / ".unzip-fresh"   # left by processes stopped while unzipping
    stale.mkdir()
    fresh.mkdir()
    hours_ago = time.time() - 2 * fmu_unzip.PARTIAL_AGE_S
    os.utime(stale, (hours_ago, hours_ago))
    folders = []
    for k in range(5):
        unzipped = fmu_unzip.unzipped(archive(tmp_path / f"P{k}.fmu", extra=str(k)))
        unzipped.release()
        folder = unzipped.folder
        used = time.time() - 100 + k                                 # used in this order, a second apart
        os.utime(folder / fmu_unzip.RECORD, (used, used))
        folders.append(folder)
    fmu_unzip.unzipped(tmp_path / "P4.fmu").release()
    left = sorted(p.name for p in cache.iterdir())
    assert left == sorted([".unzip-fresh", "mine-0123456789abcdef", "notes.txt", *(f.name for f in folders[2:])])
    assert (cache / "notes.txt").read_text() == "mine"


def test_a_file_that_is_not_an_fmu_leaves_no_folder(tmp_path, cache):
    bad = tmp_path / "GripperPlant.fmu"
    bad.write_bytes(b"not a zip archive")
    with pytest.raises(zipfile.BadZipFile):
        fmu_unzip.unzipped(bad)
    assert list(cache.iterdir()) == []


@pytest.mark.skipif(fmu_unzip.fcntl is None, reason="no fcntl: the keeping policy alone")
def test_a_folder_an_instance_uses_is_not_pruned_until_it_is_released(tmp_path, cache, monkeypatch):
    monkeypatch.setattr(fmu_unzip, "KEEP_UNZIPPED", 1)
    used = fmu_unzip.unzipped(archive(tmp_path / "A.fmu", extra="a"))
    fmu_unzip.unzipped(archive(tmp_path / "B.fmu", extra="b")).release()        # beyond the one kept: A in use
    assert fmu_unzip._complete(used.folder)
    used.release()
    fmu_unzip.unzipped(archive(tmp_path / "C.fmu", extra="c")).release()
    assert not used.folder.exists() and len(list(cache.iterdir())) == 1
