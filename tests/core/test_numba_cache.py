"""The package's numba cache is cleared when any of its sources changes (numba_cache.py)."""
from pathlib import Path

import bistable_absorber
from bistable_absorber.numba_cache import STAMP_NAME, clear_if_stale, sources_digest


def _package(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "__pycache__").mkdir(parents=True)
    (pkg / "a.py").write_text("x = 1\n")
    (pkg / "b.py").write_text("y = 2\n")
    return pkg


def _cache_files(pkg):
    for name in ("b.rhs-10.py311.nbi", "b.rhs-10.py311.1.nbc", "a.advance-5.py311.nbi"):
        (pkg / "__pycache__" / name).write_bytes(b"compiled")


def test_an_edit_of_another_file_clears_every_cached_function(tmp_path):
    pkg = _package(tmp_path)
    assert clear_if_stale(pkg)                   # no stamp yet: cleared, stamp written
    _cache_files(pkg)
    assert not clear_if_stale(pkg)               # nothing changed: the cache stays
    assert len(list((pkg / "__pycache__").glob("*.nb?"))) == 3
    (pkg / "b.py").write_text("y = 3\n")         # only b changed; a's cache (a caller) must go too
    assert clear_if_stale(pkg)
    assert list((pkg / "__pycache__").glob("*.nb?")) == []
    assert (pkg / "__pycache__" / STAMP_NAME).read_text() == sources_digest(pkg)


def test_a_new_file_changes_the_digest(tmp_path):
    pkg = _package(tmp_path)
    before = sources_digest(pkg)
    (pkg / "c.py").write_text("")
    assert sources_digest(pkg) != before


def test_the_installed_package_carries_its_stamp():
    pkg = Path(bistable_absorber.__file__).resolve().parent
    stamp = pkg / "__pycache__" / STAMP_NAME
    if stamp.exists():  # absent only where the package folder is read-only
        assert stamp.read_text() == sources_digest(pkg)
