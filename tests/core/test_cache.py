"""The form-factor cache: keys, round trips, corruption, concurrent writers, eviction."""

import dataclasses
import hashlib
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from goral.core import cache as cache_module
from goral.core.bake import compute_form_factors
from goral.core.cache import FORMAT_VERSION, CacheLookup, FormFactorCache, cache_key
from goral.core.errors import CacheError
from goral.core.formfactors import FormFactorSettings
from goral.core.geometry import PatchGeometry
from goral.core.patches import subdivide
from goral.core.samples import furnace_box
from goral.core.scene import Lamps, check


def patches_of(scene, size=0.5):
    return subdivide(check(scene), size)


@pytest.fixture(scope="module")
def baked():
    """Real patches of the furnace box and their form factors."""
    patches = patches_of(furnace_box())
    settings = FormFactorSettings()
    matrix, escape, _ = compute_form_factors(PatchGeometry(patches), settings)
    return patches, settings, matrix, escape


def some_key(label: str) -> str:
    return hashlib.sha256(label.encode()).hexdigest()


def random_factors(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    return rng.random((n, n), dtype=np.float32), rng.random(n, dtype=np.float32)


def test_round_trip_is_bit_identical(tmp_path, baked):
    patches, settings, matrix, escape = baked
    cache = FormFactorCache(tmp_path)
    key = cache_key(patches, settings)
    path = cache.store(key, matrix, escape)
    assert path == cache.path(key) and path.exists()
    found = cache.load(key, len(patches))
    assert found.status == "hit" and found.warning is None
    assert found.matrix.dtype == np.float32 and found.matrix.shape == matrix.shape
    assert found.escape.dtype == np.float32 and found.escape.shape == escape.shape
    assert found.matrix.tobytes() == matrix.tobytes()
    assert found.escape.tobytes() == escape.tobytes()


def test_miss_on_an_empty_or_missing_folder(tmp_path, baked):
    patches, settings, _, _ = baked
    key = cache_key(patches, settings)
    for folder in (tmp_path, tmp_path / "not-yet"):
        assert FormFactorCache(folder).load(key, len(patches)) == CacheLookup(None, None, "miss", None)


def test_key_ignores_materials_and_lights():
    scene = furnace_box(rho=0.5, emission=1.0)
    key = cache_key(patches_of(scene), FormFactorSettings())
    repainted = furnace_box(rho=0.9, emission=7.0)
    lit = dataclasses.replace(scene, sky=np.array([0.2, 0.3, 0.4]),
                              lamps=Lamps.make([{"kind": "point", "position": (0.5, 0.5, 0.5),
                                                 "power": (100.0, 90.0, 80.0)}]))
    for other in (repainted, lit):
        assert cache_key(patches_of(other), FormFactorSettings()) == key


def test_key_changes_when_geometry_moves():
    scene = furnace_box()
    key = cache_key(patches_of(scene), FormFactorSettings())
    nudged = scene.vertices.copy()
    nudged[0, 2] += 1e-9
    moved = dataclasses.replace(scene, vertices=nudged)
    assert cache_key(patches_of(moved), FormFactorSettings()) != key
    assert cache_key(patches_of(furnace_box(size=1.01)), FormFactorSettings()) != key
    assert cache_key(patches_of(scene, 0.25), FormFactorSettings()) != key
    two_sided = dataclasses.replace(scene, two_sided=np.ones(scene.face_count, bool))
    assert cache_key(patches_of(two_sided), FormFactorSettings()) != key


def test_key_changes_with_every_setting(baked):
    patches = baked[0]
    base = FormFactorSettings()
    changed = {"method": "hemisphere", "samples": 3, "rays": 2048, "sky_rays": 16,
               "block_rows": 32, "seed": 1}
    assert set(changed) == {f.name for f in dataclasses.fields(base)}
    keys = {cache_key(patches, base)}
    keys |= {cache_key(patches, dataclasses.replace(base, **{name: value}))
             for name, value in changed.items()}
    assert len(keys) == 1 + len(changed)


def truncate(data: bytes) -> bytes:
    return data[:-7]


def flip_payload_byte(data: bytes) -> bytes:
    data = bytearray(data)
    data[len(data) - 100] ^= 0x10
    return bytes(data)


def bad_magic(data: bytes) -> bytes:
    return b"NOTGORAL" + data[8:]


def wrong_version(data: bytes) -> bytes:
    old = f'"format": {FORMAT_VERSION},'.encode()
    new = f'"format": {FORMAT_VERSION + 1},'.encode()
    assert data.count(old) == 1 and len(old) == len(new)
    return data.replace(old, new)


def extended(data: bytes) -> bytes:
    return data + b"\0"


def emptied(data: bytes) -> bytes:
    return b""


def flipped_at(fraction: float):
    """Damage: one bit flipped at this fraction of the file (0: its first byte)."""
    def flip(data: bytes) -> bytes:
        data = bytearray(data)
        data[min(int(fraction * len(data)), len(data) - 1)] ^= 0x01
        return bytes(data)
    flip.__name__ = f"flip_at_{fraction:g}"
    return flip


def cut_at(fraction: float):
    def cut(data: bytes) -> bytes:
        return data[:int(fraction * len(data))]
    cut.__name__ = f"cut_at_{fraction:g}"
    return cut


@pytest.mark.parametrize("damage", [truncate, flip_payload_byte, bad_magic, wrong_version, extended, emptied,
                                    *(flipped_at(f) for f in (0.0, 0.01, 0.02, 0.05, 0.25, 0.5, 0.75, 0.999)),
                                    *(cut_at(f) for f in (0.01, 0.3, 0.9))])
def test_damaged_file_is_corrupt_removed_and_replaced(tmp_path, baked, damage):
    patches, settings, matrix, escape = baked
    cache = FormFactorCache(tmp_path)
    key = cache_key(patches, settings)
    path = cache.store(key, matrix, escape)
    path.write_bytes(damage(path.read_bytes()))
    found = cache.load(key, len(patches))
    assert found.status == "corrupt" and found.matrix is None and found.escape is None
    assert str(path) in found.warning and "discarded" in found.warning
    assert "recomputed" in found.warning and "\n" not in found.warning
    assert not path.exists()
    cache.store(key, matrix, escape)
    again = cache.load(key, len(patches))
    assert again.status == "hit" and again.matrix.tobytes() == matrix.tobytes()


def test_wrong_patch_count_is_corrupt(tmp_path, baked):
    patches, settings, matrix, escape = baked
    cache = FormFactorCache(tmp_path)
    key = cache_key(patches, settings)
    path = cache.store(key, matrix, escape)
    found = cache.load(key, len(patches) + 1)
    assert found.status == "corrupt" and str(path) in found.warning
    assert not path.exists()


def test_store_does_not_rewrite_a_valid_entry_but_replaces_a_corrupt_one(tmp_path):
    cache = FormFactorCache(tmp_path)
    matrix, escape = random_factors(8)
    key = some_key("once")
    path = cache.store(key, matrix, escape)
    inode = path.stat().st_ino
    cache.store(key, matrix, escape)
    assert path.stat().st_ino == inode
    path.write_bytes(b"garbage")
    cache.store(key, matrix, escape)
    assert cache.load(key, 8).status == "hit"


WRITER = """
import os, sys
import numpy as np
from goral.core.cache import FormFactorCache
folder, key, data, rounds = sys.argv[1:]
arrays = np.load(data)
cache = FormFactorCache(folder)
for _ in range(int(rounds)):
    # Remove the entry first, so every round really writes and renames a new file.
    try:
        os.unlink(cache.path(key))
    except FileNotFoundError:
        pass
    cache.store(key, arrays["matrix"], arrays["escape"])
"""


def test_concurrent_writers_never_show_a_reader_a_corrupt_entry(tmp_path):
    # A random 400-patch matrix (640 kB) rather than real F: big enough that writes take
    # a while, so renames, removals and reads really interleave.
    n = 400
    matrix, escape = random_factors(n, seed=3)
    data = tmp_path / "factors.npz"
    np.savez(data, matrix=matrix, escape=escape)
    folder = tmp_path / "cache"
    key = some_key("shared")
    writers = [subprocess.Popen([sys.executable, "-P", "-c", WRITER, str(folder), key, str(data), "60"],
                                cwd=tmp_path, stderr=subprocess.PIPE)
               for _ in range(2)]
    cache = FormFactorCache(folder)
    statuses = {"hit": 0, "miss": 0, "corrupt": 0}
    while any(writer.poll() is None for writer in writers):
        found = cache.load(key, n)
        statuses[found.status] += 1
        assert found.status != "corrupt", found.warning
        if found.status == "hit":
            assert found.matrix.tobytes() == matrix.tobytes()
            assert found.escape.tobytes() == escape.tobytes()
    for writer in writers:
        assert writer.wait() == 0, writer.stderr.read().decode()
    final = cache.load(key, n)
    assert final.status == "hit" and final.matrix.tobytes() == matrix.tobytes()
    assert not list(folder.glob("*.tmp"))
    assert statuses["corrupt"] == 0 and sum(statuses.values()) > 0


def test_eviction_drops_the_least_recently_used_entry(tmp_path):
    matrix, escape = random_factors(32)
    cache = FormFactorCache(tmp_path)
    first, second, third = some_key("first"), some_key("second"), some_key("third")
    size = cache.store(first, matrix, escape).stat().st_size
    cache.store(second, matrix, escape)
    now = time.time()
    os.utime(cache.path(first), (now - 300, now - 300))    # written first ...
    os.utime(cache.path(second), (now - 200, now - 200))
    assert cache.load(first, 32).status == "hit"            # ... but used last
    cache.limit_bytes = 2 * size + size // 2
    cache.store(third, matrix, escape)
    assert cache.path(first).exists() and cache.path(third).exists()
    assert not cache.path(second).exists()


def test_an_entry_larger_than_the_limit_is_kept_alone(tmp_path):
    matrix, escape = random_factors(16)
    cache = FormFactorCache(tmp_path, limit_bytes=10)
    old = cache.store(some_key("old"), matrix, escape)
    new = cache.store(some_key("new"), matrix, escape)
    assert new.exists() and not old.exists()
    assert cache.info()["entries"] == 1


def test_info_and_clear_touch_only_cache_files(tmp_path):
    cache = FormFactorCache(tmp_path, limit_bytes=1 << 20)
    assert cache.info() == {"folder": str(tmp_path), "entries": 0, "bytes": 0, "limit_bytes": 1 << 20,
                            "oldest_use": None, "newest_use": None}
    matrix, escape = random_factors(16)
    paths = [cache.store(some_key(str(k)), matrix, escape) for k in range(3)]
    unrelated = [tmp_path / "notes.txt", tmp_path / "mine.goralff", tmp_path / (some_key("x") + ".npy")]
    for path in unrelated:
        path.write_text("keep me")
    (tmp_path / "sub").mkdir()
    stale = tmp_path / f"{some_key('crashed')}.abc123_x.goralff.tmp"
    fresh = tmp_path / f"{some_key('writing')}.def456.goralff.tmp"
    stale.write_bytes(b"partial")
    fresh.write_bytes(b"partial")
    os.utime(stale, (time.time() - 3600,) * 2)
    info = cache.info()
    assert info["entries"] == 3
    assert info["bytes"] == sum(path.stat().st_size for path in paths)
    assert info["oldest_use"] <= info["newest_use"]
    assert info["newest_use"].endswith("+00:00")
    assert cache.clear() == 3
    assert not any(path.exists() for path in paths) and not stale.exists()
    assert fresh.exists()  # possibly a store still running elsewhere
    assert all(path.read_text() == "keep me" for path in unrelated)
    assert (tmp_path / "sub").is_dir()
    assert cache.info()["entries"] == 0 and cache.clear() == 0


def test_unwritable_folder_raises_cache_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    cache = FormFactorCache(blocker / "cache")
    with pytest.raises(CacheError, match="--no-cache"):
        cache.store(some_key("k"), *random_factors(4))
    assert blocker.read_text() == "not a folder"


def test_failed_rename_raises_and_leaves_no_temp_file(tmp_path, monkeypatch):
    def refuse(source, target):
        raise OSError(30, "Read-only file system")

    monkeypatch.setattr(cache_module.os, "replace", refuse)
    cache = FormFactorCache(tmp_path)
    with pytest.raises(CacheError, match="Read-only file system.*--cache DIR"):
        cache.store(some_key("k"), *random_factors(4))
    assert list(tmp_path.iterdir()) == []


def test_full_disk_raises_and_leaves_no_temp_file(tmp_path, monkeypatch):
    def fill(file, key, matrix, escape):
        file.write(b"GORALFF\0 half a header")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(cache_module, "_write_dense", fill)
    cache = FormFactorCache(tmp_path)
    with pytest.raises(CacheError, match="No space left"):
        cache.store(some_key("k"), *random_factors(4))
    assert list(tmp_path.iterdir()) == []


def test_bad_arguments_are_rejected(tmp_path):
    cache = FormFactorCache(tmp_path)
    with pytest.raises(ValueError, match="64 lowercase hex"):
        cache.load("../escape", 4)
    matrix, escape = random_factors(4)
    with pytest.raises(ValueError, match=r"\(4, 4\) and \(3,\)"):
        cache.store(some_key("k"), matrix, escape[:3])
    with pytest.raises(CacheError, match="limit"):
        FormFactorCache(tmp_path, limit_bytes=-1)


def test_default_folder_honours_goral_cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("GORAL_CACHE_DIR", str(tmp_path / "mine"))
    assert FormFactorCache().folder == tmp_path / "mine"
    assert FormFactorCache().limit_bytes == 8 << 30


@pytest.mark.skipif(sys.platform in ("win32", "darwin"), reason="XDG applies on Linux and BSD")
def test_default_folder_honours_xdg_cache_home(tmp_path, monkeypatch):
    monkeypatch.delenv("GORAL_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert FormFactorCache().folder == tmp_path / "xdg" / "goral" / "form_factors"
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    for unset in ("", "relative/cache"):
        monkeypatch.setenv("XDG_CACHE_HOME", unset)
        assert FormFactorCache().folder == tmp_path / "home" / ".cache" / "goral" / "form_factors"


@pytest.fixture(scope="module")
def sparse_baked():
    """Sparse rows of a Cornell box in several blocks, with their boundaries."""
    from goral.core import formfactors, sparse
    from goral.core.samples import cornell_box

    patches = patches_of(cornell_box(), 0.1)
    settings = FormFactorSettings(method="hemisphere", rays=64, block_rows=40)
    geometry = PatchGeometry(patches)
    boundaries = formfactors.row_blocks(len(patches), settings)
    blocks = [sparse.compute_block(geometry, lo, hi, settings) for lo, hi in boundaries]
    escape = np.concatenate([block.escape for block in blocks])
    return patches, settings, boundaries, blocks, escape


def test_sparse_round_trip_is_bit_identical_block_by_block(tmp_path, sparse_baked):
    patches, settings, boundaries, blocks, escape = sparse_baked
    cache = FormFactorCache(tmp_path)
    key = cache_key(patches, settings, "sparse")
    cache.store_sparse(key, iter(blocks), escape)
    found = cache.load(key, len(patches), boundaries)
    assert found.status == "hit" and len(found.matrix) == len(blocks) > 1
    for stored, loaded in zip(blocks, found.matrix):
        assert (loaded.start, loaded.stop, loaded.size) == (stored.start, stored.stop, stored.size)
        for name in ("indptr", "indices", "values", "escape"):
            assert np.array_equal(getattr(loaded, name), getattr(stored, name)), name
    assert found.escape.tobytes() == escape.tobytes()


def test_sparse_and_dense_entries_never_share_a_key_or_pass_for_each_other(tmp_path, sparse_baked):
    patches, settings, boundaries, blocks, escape = sparse_baked
    assert cache_key(patches, settings, "sparse") != cache_key(patches, settings, "dense")
    cache = FormFactorCache(tmp_path)
    key = cache_key(patches, settings, "sparse")
    cache.store_sparse(key, blocks, escape)
    found = cache.load(key, len(patches))                          # asked for a dense one
    assert found.status == "corrupt" and "sparse matrix, expected a dense" in found.warning


@pytest.mark.parametrize("damage", [truncate, flip_payload_byte, extended])
def test_damaged_sparse_file_is_corrupt(tmp_path, sparse_baked, damage):
    patches, settings, boundaries, blocks, escape = sparse_baked
    cache = FormFactorCache(tmp_path)
    key = cache_key(patches, settings, "sparse")
    path = cache.store_sparse(key, blocks, escape)
    path.write_bytes(damage(path.read_bytes()))
    found = cache.load(key, len(patches), boundaries)
    assert found.status == "corrupt" and not path.exists() and "recomputed" in found.warning
