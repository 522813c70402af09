"""On-disk cache of form factors, keyed by geometry and form-factor settings.

F and the escape fractions depend only on the patches' geometry and on
`FormFactorSettings`, so a re-bake after changing colours, emission or lamps reuses
them; moving geometry changes the key and recomputes.

File format, one file per key, ``<key>.goralff`` (key: 64 hex digits of sha256):

- 8 bytes: magic ``b"GORALFF\\0"``
- 4 bytes: header length H, uint32 little-endian (the header fills the first HEADER_BYTES)
- H bytes: UTF-8 JSON, space-padded, ``{"format": FORMAT_VERSION, "key": key, "kind": …,
  "patches": n (rows), "columns": m, "entries": e, "extra": k, "payload_bytes": …,
  "sha256": payload digest}``
- payload of a "dense" entry: F, (n, n) float32 little-endian, row-major, then escape,
  (n,) float32
- payload of a "sparse" entry (rows in compressed form, ``sparse.SparseBlock``): for each
  row block in order its columns (e_b,) int32 then its values (e_b,) float32, then the row
  pointers of all rows, (n + 1,) int64, then escape, (n,) float32, then k float64 per row
  (the points a final gather's rows were gathered at, for one)

The header is written last, over a placeholder of the same size, so F is streamed to the
file block by block and never held whole.

A file is written to a temporary name in the same folder (``<key>.<random>.goralff.tmp``),
fsynced, then renamed over the entry with `os.replace`, so readers see either no entry
or a complete one. Eviction is least-recently-used by modification time, which a hit
refreshes (access times are unreliable: most systems mount with relatime or noatime).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
import sys
import tempfile
import time
from contextlib import suppress
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from .errors import CacheError
from .formfactors import REVISION, FormFactorSettings, rows_per_block
from .patches import Patches

FORMAT_VERSION = 2
MAGIC = b"GORALFF\0"
DEFAULT_LIMIT = 8 << 30  # 8 GiB: about twenty n = 10,000 scenes (400 MB each)
DTYPE = np.dtype("<f4")
SUFFIX = ".goralff"
_ENTRY = re.compile(r"[0-9a-f]{64}\.goralff")
_TEMP = re.compile(r"[0-9a-f]{64}\.[a-z0-9_]+\.goralff\.tmp")
_KEY = re.compile(r"[0-9a-f]{64}")
HEADER_BYTES = 512  # magic, length and JSON; payloads start 64-byte aligned
_MAX_HEADER = 4096  # far above any real header; bounds what garbage can make us read
INDEX = np.dtype("<i4")
EXTRA = np.dtype("<f8")
POINTER = np.dtype("<i8")
_CHUNK = 16 << 20  # hash and copy in 16 MiB pieces: fast, and no second 400 MB buffer
# A temporary file untouched this long belongs to a crashed writer, not a running one.
STALE_TEMP_SECONDS = 60.0
# The patch arrays F depends on; rho, emission and shading nodes do not change F.
KEY_ARRAYS = ("corners", "is_triangle", "side", "twin")


@dataclass(frozen=True)
class CacheLookup:
    """The result of `FormFactorCache.load`.

    Attributes
    ----------
    matrix : on a hit, F: (n, n) float32 (dense), or a list of ``SparseBlock`` (sparse)
    escape : (n,) float32 or None, share of each patch's hemisphere open to sky, on a hit
    status : "hit", "miss" or "corrupt"
    warning : one line for the user (a discarded file, an unreadable cache), or None
    extra : (n, k) float64 stored with sparse rows, or None
    """

    matrix: np.ndarray | None
    escape: np.ndarray | None
    status: str
    warning: str | None = None
    extra: np.ndarray | None = None


class _Corrupt(Exception):
    """An entry that is not a complete, current Goral form-factor file; says why."""


def cache_key(patches: Patches, settings: FormFactorSettings, kind: str = "dense") -> str:
    """sha256 hex digest of the patch arrays that determine F, the settings, the kind of
    matrix ("dense" or "sparse") and the format."""
    count = len(patches.corners)
    for name in KEY_ARRAYS:
        expected = (count, 4, 3) if name == "corners" else (count,)
        if np.shape(getattr(patches, name)) != expected:
            raise ValueError(f"patch {name} must be {expected}, got {np.shape(getattr(patches, name))}")
    digest = hashlib.sha256(f"goral form factors, format {FORMAT_VERSION}, revision {REVISION}, "
                            f"{kind}\n".encode())
    for name in KEY_ARRAYS:
        array = np.asarray(getattr(patches, name))
        # Little-endian bytes with dtype and shape, so equal arrays give one key anywhere.
        array = np.ascontiguousarray(array, array.dtype.newbyteorder("<"))
        digest.update(f"{name} {array.dtype.str} {array.shape}\n".encode())
        digest.update(memoryview(array.reshape(-1)).cast("B"))
    fields = dataclasses.asdict(settings)
    # Each block draws its own random numbers, so its boundaries are part of what F is.
    fields["block_rows"] = rows_per_block(count, settings)
    digest.update(json.dumps(fields, sort_keys=True).encode())
    return digest.hexdigest()


def default_folder() -> Path:
    """The per-user cache folder: $GORAL_CACHE_DIR, else the platform's user cache.

    Linux and BSD: $XDG_CACHE_HOME/goral/form_factors or ~/.cache/goral/form_factors;
    macOS: ~/Library/Caches/goral/form_factors; Windows: %LOCALAPPDATA%\\goral\\cache\\form_factors.
    """
    env = os.environ
    if env.get("GORAL_CACHE_DIR"):
        return Path(env["GORAL_CACHE_DIR"]).expanduser()
    if sys.platform == "win32":
        base = Path(env.get("LOCALAPPDATA") or Path.home() / "AppData" / "Local")
        return base / "goral" / "cache" / "form_factors"
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches" / "goral" / "form_factors"
    # The XDG spec says a relative XDG_CACHE_HOME is invalid and must be ignored.
    xdg = env.get("XDG_CACHE_HOME", "")
    base = Path(xdg) if os.path.isabs(xdg) else Path.home() / ".cache"
    return base / "goral" / "form_factors"


class FormFactorCache:
    """Form-factor files in one folder, written once, evicted least recently used first.

    Parameters
    ----------
    folder : where entries live; None for `default_folder()`. Created on first store.
    limit_bytes : total size of entries kept after a store (default 8 GiB). The entry
        just written is never evicted, so one entry larger than the limit stays alone.
    """

    def __init__(self, folder: Path | str | None = None, limit_bytes: int = DEFAULT_LIMIT):
        if not isinstance(limit_bytes, int) or limit_bytes < 0:
            raise CacheError(f"cache size limit must be a whole number of bytes ≥ 0, got {limit_bytes!r}")
        self.folder = default_folder() if folder is None else Path(folder).expanduser()
        self.limit_bytes = limit_bytes

    def path(self, key: str) -> Path:
        """Where the entry for key lives (whether or not it exists)."""
        if not isinstance(key, str) or not _KEY.fullmatch(key):
            raise ValueError(f"cache key must be 64 lowercase hex digits, got {key!r}")
        return self.folder / (key + SUFFIX)

    def load(self, key: str, patch_count: int, boundaries: list[tuple[int, int]] | None = None,
             columns: int | None = None, extra: int = 0) -> CacheLookup:
        """F and escape for key if a valid entry for patch_count patches (rows) exists.

        Dense unless ``boundaries`` (the row blocks, in order) ask for a sparse entry,
        which comes back as one ``SparseBlock`` per boundary, of ``columns`` columns
        (patch_count if None) and ``extra`` float64 per row. A corrupt entry (truncated,
        bad magic, other format version or kind, wrong patch count, checksum mismatch) is
        removed so the next store can replace it.
        """
        path = self.path(key)
        kind = "dense" if boundaries is None else "sparse"
        shape = (patch_count if columns is None else columns, extra)
        try:
            with open(path, "rb", buffering=0) as file:
                opened = os.fstat(file.fileno())
                try:
                    header, payload = _read(file, key, patch_count, kind, shape, keep=True)
                    problem = None
                except _Corrupt as error:
                    problem = str(error)
        except (FileNotFoundError, NotADirectoryError):
            return CacheLookup(None, None, "miss")
        except OSError as error:
            return CacheLookup(None, None, "miss", f"could not read form-factor cache file {path}: "
                               f"{error.strerror or error}; the form factors will be recomputed")
        rows_extra = None
        if problem is None:
            try:
                if boundaries is None:
                    matrix, escape = _dense(payload, patch_count)
                else:
                    matrix, escape, rows_extra = _sparse(payload, patch_count, header["entries"], shape, boundaries)
            except _Corrupt as error:
                problem = str(error)
        if problem is not None:  # removed only now it is closed: Windows cannot unlink an open file
            return self._discard(path, opened, problem)
        with suppress(OSError):
            os.utime(path)  # last use, for LRU eviction
        return CacheLookup(matrix, escape, "hit", extra=rows_extra)

    def store(self, key: str, matrix, escape: np.ndarray) -> Path:
        """Write dense F (n, n) and escape (n,) as float32 under key, atomically; return the path.

        ``matrix`` is an (n, n) array, or an iterable of row blocks (r, n) in order,
        which is streamed to the file without ever holding all of F.

        If a valid entry already exists it is kept, not rewritten. Concurrent stores of
        one key each write their own temporary file; the last rename wins, and both
        files are complete and identical. Afterwards least-recently-used entries are
        evicted until the folder is under the limit, except the one just stored.

        Raises
        ------
        CacheError
            If the folder cannot be written (read-only, disk full); no temporary file is left.
        """
        escape = np.ascontiguousarray(escape, DTYPE)
        n = escape.shape[0] if escape.ndim == 1 else -1
        if isinstance(matrix, np.ndarray):
            if matrix.shape != (n, n):
                raise ValueError(f"form factors must be (n, n) and escape (n,), "
                                 f"got {matrix.shape} and {escape.shape}")
            matrix = [matrix]
        return self._store(key, "dense", n, (n, 0), lambda file: _write_dense(file, key, matrix, escape))

    def store_sparse(self, key: str, blocks, escape: np.ndarray, columns: int | None = None,
                     extra: np.ndarray | None = None) -> Path:
        """Write sparse rows, given as ``SparseBlock`` s in row order (streamed), their escape
        (n,) and optional ``extra`` (n, k) float64 under key, atomically, as :meth:`store` does."""
        escape = np.ascontiguousarray(escape, DTYPE)
        n = len(escape)
        extra = np.zeros((n, 0)) if extra is None else np.ascontiguousarray(extra, EXTRA)
        shape = (n if columns is None else columns, extra.shape[1])
        return self._store(key, "sparse", n, shape,
                           lambda file: _write_sparse(file, key, blocks, escape, shape[0], extra))

    def _store(self, key: str, kind: str, n: int, shape: tuple[int, int], write) -> Path:
        path = self.path(key)
        if self._valid(path, key, n, kind, shape):
            with suppress(OSError):
                os.utime(path)
            return path
        temp = None
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            descriptor, temp = tempfile.mkstemp(prefix=key + ".", suffix=SUFFIX + ".tmp", dir=self.folder)
            with os.fdopen(descriptor, "wb") as file:
                write(file)
                file.flush()
                os.fsync(file.fileno())
            try:
                os.replace(temp, path)
            except OSError:
                # Windows refuses to replace a file another process has open; if that
                # file is already a valid entry, the store has nothing left to do.
                if not self._valid(path, key, n, kind, shape):
                    raise
                os.unlink(temp)
            temp = None
            _sync_folder(self.folder)
        except OSError as error:
            raise CacheError(f"cannot write form-factor cache in {self.folder}: {error.strerror or error}; "
                             f"pass --cache DIR to use another folder, or --no-cache") from None
        finally:
            if temp is not None:
                _remove(Path(temp))
        self._evict(keep=path)
        return path

    def info(self) -> dict:
        """Folder, entry count, total bytes, limit bytes and oldest/newest last use (ISO 8601, UTC)."""
        entries = self._entries()
        uses = [mtime for _, _, mtime in entries]
        return {
            "folder": str(self.folder),
            "entries": len(entries),
            "bytes": sum(size for _, size, _ in entries),
            "limit_bytes": self.limit_bytes,
            "oldest_use": _iso(min(uses)) if uses else None,
            "newest_use": _iso(max(uses)) if uses else None,
        }

    def clear(self) -> int:
        """Remove every entry and stale temporary file; return how many entries went.

        Only files named like Goral cache files are touched; temporary files still being
        written by a store elsewhere are left to it.
        """
        removed = sum(_remove(path) for path, _, _ in self._entries())
        self._remove_stale_temps()
        return removed

    def _valid(self, path: Path, key: str, patch_count: int, kind: str = "dense",
               shape: tuple[int, int] | None = None) -> bool:
        try:
            with open(path, "rb", buffering=0) as file:
                _read(file, key, patch_count, kind, shape or (patch_count, 0), keep=False)
            return True
        except (OSError, _Corrupt):
            return False

    def _discard(self, path: Path, read: os.stat_result, reason: str) -> CacheLookup:
        outcome = "discarded it"
        try:
            # Remove only the file we read: a writer may have renamed a good one into place since.
            if os.path.samestat(read, os.stat(path)):
                os.unlink(path)
        except FileNotFoundError:
            pass
        except OSError as error:
            outcome = f"could not remove it ({error.strerror or error})"
        return CacheLookup(None, None, "corrupt", f"form-factor cache file {path} is corrupt ({reason}); "
                           f"{outcome}, the form factors will be recomputed")

    def _entries(self) -> list[tuple[Path, int, float]]:
        """(path, size, last use) of each entry file in the folder."""
        found = []
        try:
            with os.scandir(self.folder) as listing:
                for item in listing:
                    if _ENTRY.fullmatch(item.name) and item.is_file(follow_symlinks=False):
                        with suppress(FileNotFoundError):  # evicted by another process meanwhile
                            stat = item.stat(follow_symlinks=False)
                            found.append((Path(item.path), stat.st_size, stat.st_mtime))
        except (FileNotFoundError, NotADirectoryError):
            pass
        return found

    def _evict(self, keep: Path) -> None:
        entries = self._entries()
        total = sum(size for _, size, _ in entries)
        for path, size, _ in sorted(entries, key=lambda entry: (entry[2], entry[0].name)):
            if total <= self.limit_bytes:
                break
            if path != keep:
                _remove(path)
                total -= size
        self._remove_stale_temps()

    def _remove_stale_temps(self) -> None:
        try:
            with os.scandir(self.folder) as listing:
                temps = [Path(item.path) for item in listing if _TEMP.fullmatch(item.name)]
        except (FileNotFoundError, NotADirectoryError):
            return
        now = time.time()
        for temp in temps:
            with suppress(OSError):
                if now - temp.stat().st_mtime > STALE_TEMP_SECONDS:
                    os.unlink(temp)


def _header(key: str, kind: str, n: int, shape: tuple[int, int], entries: int, payload: int,
            checksum: str) -> bytes:
    fields = {"format": FORMAT_VERSION, "key": key, "kind": kind, "patches": n, "columns": shape[0],
              "extra": shape[1], "entries": entries, "payload_bytes": payload, "sha256": checksum}
    text = json.dumps(fields, sort_keys=True).encode()
    room = HEADER_BYTES - len(MAGIC) - 4
    if len(text) > room:
        raise ValueError(f"cache header of {len(text)} bytes does not fit in {room}")
    return MAGIC + room.to_bytes(4, "little") + text.ljust(room)


class _Payload:
    """Writes the payload after a placeholder header, hashing it as it goes."""

    def __init__(self, file):
        self.file = file
        self.digest = hashlib.sha256()
        self.bytes = 0
        file.write(b"\0" * HEADER_BYTES)

    def write(self, array: np.ndarray) -> None:
        part = memoryview(np.ascontiguousarray(array).reshape(-1)).cast("B")
        for lo in range(0, len(part), _CHUNK):
            self.digest.update(part[lo:lo + _CHUNK])
            self.file.write(part[lo:lo + _CHUNK])
        self.bytes += len(part)

    def finish(self, key: str, kind: str, n: int, shape: tuple[int, int], entries: int) -> None:
        self.file.seek(0)
        self.file.write(_header(key, kind, n, shape, entries, self.bytes, self.digest.hexdigest()))


def _write_dense(file, key: str, row_blocks, escape: np.ndarray) -> None:
    n = len(escape)
    payload = _Payload(file)
    rows = 0
    for block in row_blocks:
        block = np.ascontiguousarray(block, DTYPE)
        if block.ndim != 2 or block.shape[1] != n:
            raise ValueError(f"form-factor rows must be (r, {n}), got {block.shape}")
        rows += len(block)
        payload.write(block)
    if rows != n:
        raise ValueError(f"form factors must have {n} rows, got {rows}")
    payload.write(escape)
    payload.finish(key, "dense", n, (n, 0), n * n)


def _write_sparse(file, key: str, blocks, escape: np.ndarray, columns: int, extra: np.ndarray) -> None:
    n = len(escape)
    payload = _Payload(file)
    pointers = [np.zeros(1, POINTER)]
    rows = 0
    for block in blocks:
        if block.start != rows or block.size != columns:
            raise ValueError(f"sparse blocks must cover rows 0..{n} in order, got {block.start}:{block.stop}")
        payload.write(np.asarray(block.indices, INDEX))
        payload.write(np.asarray(block.values, DTYPE))
        pointers.append(pointers[-1][-1] + np.asarray(block.indptr[1:], POINTER))
        rows = block.stop
    if rows != n:
        raise ValueError(f"sparse form factors must have {n} rows, got {rows}")
    indptr = np.concatenate(pointers)
    payload.write(indptr)
    payload.write(escape)
    payload.write(extra)
    payload.finish(key, "sparse", n, (columns, extra.shape[1]), int(indptr[-1]))


def _payload_bytes(kind: str, n: int, entries: int, extra: int) -> int:
    if kind == "dense":
        return DTYPE.itemsize * n * (n + 1)
    return ((INDEX.itemsize + DTYPE.itemsize) * entries + POINTER.itemsize * (n + 1) + DTYPE.itemsize * n
            + EXTRA.itemsize * n * extra)


def _read(file, key: str, patch_count: int, kind: str, shape: tuple[int, int],
          keep: bool) -> tuple[dict, np.ndarray | None]:
    """Check and read an entry from an unbuffered file; raise _Corrupt saying what is wrong.

    Returns the header and, with keep, the payload as one uint8 array (read straight into
    it); without, the payload is only checksummed, through a small buffer.
    """
    start = file.read(len(MAGIC) + 4)
    if len(start) < len(MAGIC) + 4 or start[:len(MAGIC)] != MAGIC:
        raise _Corrupt("not a Goral form-factor file")
    length = int.from_bytes(start[len(MAGIC):], "little")
    if length > _MAX_HEADER:
        raise _Corrupt(f"header length {length} is implausible")
    try:
        header = json.loads(_read_exact(file, bytearray(length)).decode())
        version, n, checksum, entries = header["format"], header["patches"], header["sha256"], header["entries"]
    except (ValueError, KeyError, TypeError):
        raise _Corrupt("unreadable header") from None
    if not isinstance(n, int) or not isinstance(checksum, str) or not isinstance(entries, int) or entries < 0:
        raise _Corrupt("unreadable header")
    if version != FORMAT_VERSION:
        raise _Corrupt(f"format version {version}, expected {FORMAT_VERSION}")
    if n != patch_count:
        raise _Corrupt(f"{n} patches, expected {patch_count}")
    if header.get("kind") != kind:
        raise _Corrupt(f"a {header.get('kind')} matrix, expected a {kind} one")
    if [header.get("columns"), header.get("extra")] != list(shape):
        raise _Corrupt(f"{header.get('columns')} columns and {header.get('extra')} extra values a row, "
                       f"expected {shape[0]} and {shape[1]}")
    payload = _payload_bytes(kind, n, entries, shape[1])
    if header.get("key") != key or header.get("payload_bytes") != payload:
        raise _Corrupt("header does not match the entry")
    size = os.fstat(file.fileno()).st_size
    if size != len(start) + length + payload:
        raise _Corrupt(f"{size} bytes, expected {len(start) + length + payload}")
    values = np.empty(payload, np.uint8) if keep else None
    target = memoryview(values) if keep else memoryview(bytearray(min(payload, _CHUNK)))
    digest = hashlib.sha256()
    for lo in range(0, payload, _CHUNK):
        piece = min(_CHUNK, payload - lo)
        chunk = target[lo:lo + piece] if keep else target[:piece]
        digest.update(_read_exact(file, chunk))
    if digest.hexdigest() != checksum:
        raise _Corrupt("checksum mismatch")
    return header, values


def _dense(payload: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    values = payload.view(DTYPE)
    return values[:n * n].reshape(n, n), values[n * n:]


def _sparse(payload: np.ndarray, n: int, entries: int, shape: tuple[int, int], boundaries: list[tuple[int, int]]):
    """The entry's rows as one SparseBlock per boundary, escape and extra (views of the payload)."""
    from .sparse import SparseBlock

    columns, width = shape
    end = len(payload) - EXTRA.itemsize * n * width
    tail = POINTER.itemsize * (n + 1) + DTYPE.itemsize * n
    indptr = payload[end - tail:end - DTYPE.itemsize * n].view(POINTER)
    escape = payload[end - DTYPE.itemsize * n:end].view(DTYPE)
    extra = payload[end:].view(EXTRA).reshape(n, width)
    if indptr[0] != 0 or indptr[-1] != entries or np.any(np.diff(indptr) < 0):
        raise _Corrupt("row pointers do not match the entries")
    if not boundaries or boundaries[0][0] != 0 or boundaries[-1][1] != n:
        raise ValueError(f"row blocks must cover rows 0..{n}")
    blocks, offset = [], 0
    for lo, hi in boundaries:
        count = int(indptr[hi] - indptr[lo])
        indices = payload[offset:offset + INDEX.itemsize * count].view(INDEX)
        offset += INDEX.itemsize * count
        values = payload[offset:offset + DTYPE.itemsize * count].view(DTYPE)
        offset += DTYPE.itemsize * count
        if count and (indices.min() < 0 or indices.max() >= columns):
            raise _Corrupt("a column index is out of range")
        blocks.append(SparseBlock(lo, hi, columns, indptr[lo:hi + 1] - indptr[lo], indices, values,
                                  escape[lo:hi], 0))
    return blocks, escape, extra


def _read_exact(file, buffer):
    """Fill buffer (bytearray or memoryview) from file, or raise _Corrupt if the file ends."""
    view = memoryview(buffer)
    filled = 0
    while filled < len(view):
        count = file.readinto(view[filled:])
        if not count:
            raise _Corrupt("file is truncated")
        filled += count
    return buffer


def _remove(path: Path) -> bool:
    """Unlink path if it is there; True if this call removed it."""
    try:
        os.unlink(path)
        return True
    except OSError:
        return False


def _sync_folder(folder: Path) -> None:
    """Make the rename durable too (POSIX only: Windows cannot open a directory)."""
    if os.name != "posix":
        return
    with suppress(OSError):  # the entry is complete either way; only crash durability is lost
        descriptor = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(descriptor)
        finally:
            os.close(descriptor)


def _iso(timestamp: float) -> str:
    return datetime.fromtimestamp(timestamp, timezone.utc).isoformat(timespec="seconds")
