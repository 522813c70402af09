"""Where a bake's files go: checked before any work, written under temporary names, moved into place.

No ``bpy`` here: the checks serve the headless bake, and can serve the add-on and a
``goral check`` command, and are unit-tested under plain pytest.
"""

from __future__ import annotations

import hashlib
import os
import re
import socket
import stat
import tempfile
import unicodedata
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from ..core.errors import GoralError

# Blender's FILE_MAX: a path buffer of 1024 bytes with its terminating NUL. Blender cannot
# open a .blend whose absolute path is longer, and saving one writes nothing at all.
BLENDER_PATH_MAX = 1024


class UsageError(GoralError):
    """The command line asks for something that cannot be done (exit 2)."""


@dataclass(frozen=True)
class Output:
    """One file a bake writes, and the flag that named it (for messages)."""

    flag: str                  # "-o", "--render", "--report"
    path: Path
    blend: bool = False        # Blender saves it, so Blender's path limit applies
    default: bool = False      # not given: the default beside the input

    def __str__(self) -> str:
        return f"the default output {self.path}" if self.default else f"{self.flag} {self.path}"


# --- temporary names ---------------------------------------------------------------------
# ".goral-<host>-<pid>-<8 random><suffix>": short whatever the final name's length, hidden,
# and telling which process on which machine owns it, so a later bake can remove the ones
# a killed bake left and never those of a bake still running (a folder may be shared
# between machines, whose pids mean nothing here). The suffix stays: Blender and
# OpenImageIO choose the format from it.
_HOST = hashlib.sha1(socket.gethostname().encode()).hexdigest()[:6]
_TEMPORARY = re.compile(r"\.goral-(?P<host>[0-9a-f]{6})-(?P<pid>[0-9]+)-[a-z0-9_]{8}(\..*)?")
_LONGEST_SUFFIX = 16


def _prefix() -> str:
    return f".goral-{_HOST}-{os.getpid()}-"


def _suffix(path: Path) -> str:
    suffix = path.suffix
    return suffix if len(os.fsencode(suffix)) <= _LONGEST_SUFFIX else ""


def temporary_name_bytes(final: Path) -> int:
    """How long the temporary name of ``final`` is, in bytes (mkstemp adds 8 characters)."""
    return len(os.fsencode(_prefix() + "x" * 8 + _suffix(final)))


def temporary(final: Path, suffix: str | None = None) -> Path:
    """A new empty file beside ``final`` (its folders made) under Goral's temporary naming."""
    final.parent.mkdir(parents=True, exist_ok=True)
    # Resolved: mkstemp reads its folder by os.path.abspath, which takes "link/.." for "."
    # (not for the folder above the link's target), and the temporary must be made beside
    # the final, on its file system, so that moving it into place is a rename.
    handle, name = tempfile.mkstemp(prefix=_prefix(), suffix=_suffix(final) if suffix is None else suffix,
                                    dir=final.parent.resolve())
    os.close(handle)
    # mkstemp makes it private (0600); an output written into it, as the report is, keeps
    # the mode a plain new file gets, as the renders and the .blend (written anew) do.
    os.chmod(name, 0o666 & ~_umask())
    return Path(name)


def _umask() -> int:
    """This process's umask, read without changing it (os.umask sets it, racing other threads)."""
    try:
        with open("/proc/self/status") as status:
            return next(int(line.split()[1], 8) for line in status if line.startswith("Umask:"))
    except (OSError, StopIteration, ValueError, IndexError):
        return 0o022


def pid_alive(pid: int) -> bool:
    """Whether a process with this id runs on this machine (another user's counts)."""
    if pid == os.getpid():
        return True
    if os.name == "nt":                       # os.kill(pid, 0) would terminate it there
        import ctypes

        kernel = ctypes.WinDLL("kernel32", use_last_error=True)
        handle = kernel.OpenProcess(0x1000, False, pid)   # PROCESS_QUERY_LIMITED_INFORMATION
        if not handle:
            return ctypes.get_last_error() == 5           # access denied: it exists
        code = ctypes.c_ulong()
        kernel.GetExitCodeProcess(handle, ctypes.byref(code))
        kernel.CloseHandle(handle)
        return code.value == 259                          # STILL_ACTIVE
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def sweep(folders) -> list[Path]:
    """Remove from these folders the temporaries that bakes on this machine left when they
    were killed (their process is gone); returns what was removed."""
    removed = []
    for folder in dict.fromkeys(Path(f) for f in folders):
        try:
            entries = list(os.scandir(folder))
        except OSError:
            continue                          # not there yet (made when written), or unreadable
        for entry in entries:
            match = _TEMPORARY.fullmatch(entry.name)
            if not match or match["host"] != _HOST or pid_alive(int(match["pid"])):
                continue
            try:
                if entry.is_file(follow_symlinks=False):
                    os.unlink(entry.path)
                    removed.append(Path(entry.path))
            except OSError:
                pass                          # another bake swept it first, or not ours to remove
    return removed


def move_into_place(staged: list[tuple[Path, Path]]) -> None:
    """Move each (temporary, final) into place, all or nothing: the files the moves replace
    are kept aside until every move has worked, and put back if one fails."""
    placed, kept = [], []
    try:
        for temporary_path, final in staged:
            if final.exists():
                aside = temporary(final)
                os.replace(final, aside)
                kept.append((aside, final))
            os.replace(temporary_path, final)
            placed.append(final)
    except BaseException:
        for final in placed:
            final.unlink(missing_ok=True)
        for aside, final in kept:
            os.replace(aside, final)
        raise
    for aside, _ in kept:
        aside.unlink(missing_ok=True)


# --- is it the same file? ----------------------------------------------------------------
@dataclass(frozen=True)
class Folding:
    """Which names a folder's file system takes for the same: "A" and "a" (case), and
    "é" composed and decomposed (Unicode normalisation)."""

    case: bool = False
    unicode: bool = False

    def key(self, name: str) -> str:
        if self.unicode:
            name = unicodedata.normalize("NFC", name)
        return name.casefold() if self.case else name


def folding(folder: Path) -> Folding:
    """Ask the file system itself: make a file with a mixed-case, accented name in
    ``folder`` and look it up under the other case and the other normalisation.

    Whether a file system folds case is a property of each folder's file system (and on
    ext4 with casefold, of each folder), not of the OS: Linux ext4 does not fold, macOS
    APFS and HFS+ usually fold case and normalisation, Windows NTFS folds case, a FAT or
    SMB mount folds on any OS. os.path.normcase guesses from the OS and so is wrong on two
    of these; a probe is right on all. The folder must be writable (outputs' folders are
    checked for that first); a probe that cannot be made answers "folds", which at worst
    refuses two names that were different files.
    """
    name = "Goral-Case-\u00c9"               # É composed (NFC)
    try:
        probe = temporary(folder / "x", suffix=f".{name}")
    except (OSError, UnicodeError):
        try:
            probe = temporary(folder / "x", suffix=".Goral-Case")
        except OSError:
            return Folding(case=True, unicode=True)
        try:
            return Folding(case=os.path.lexists(probe.with_name(probe.name.swapcase())))
        finally:
            probe.unlink(missing_ok=True)
    try:
        return Folding(case=os.path.lexists(probe.with_name(probe.name.swapcase())),
                       unicode=os.path.lexists(probe.with_name(unicodedata.normalize("NFD", probe.name))))
    finally:
        probe.unlink(missing_ok=True)


def identity(path: Path, folds: Callable[[Path], Folding] = folding) -> tuple:
    """What names the file ``path`` is or will be: the device and inode of the nearest part
    that exists (after symlinks), and the names below it that do not exist yet, as that
    folder's file system compares them. Two paths are one file exactly when these agree."""
    resolved = Path(path).absolute()         # not abspath: "link/.." is where the link leads, then up
    try:
        resolved = resolved.resolve()
    except (OSError, RuntimeError):           # a symlink loop: the name itself is what gets replaced
        pass
    existing, missing = resolved, []
    while not os.path.lexists(existing) and existing != existing.parent:
        missing.append(existing.name)
        existing = existing.parent
    try:
        info = os.stat(existing)
    except OSError:
        info = os.lstat(existing)
    rules = folds(existing) if missing else Folding()
    return info.st_dev, info.st_ino, tuple(rules.key(name) for name in reversed(missing))


# --- the checks --------------------------------------------------------------------------
def _limits(folder: Path) -> tuple[int, int | None]:
    """The file system's longest name and path in bytes (PATH_MAX counts the NUL)."""
    try:
        return os.pathconf(folder, "PC_NAME_MAX"), os.pathconf(folder, "PC_PATH_MAX")
    except (AttributeError, OSError, ValueError):       # Windows has no pathconf
        return 255, None


def _located(path: Path) -> Path:
    """The absolute path the OS writes ``path`` at: its folder with symlinks and ".." resolved
    as the OS does, its own name kept (a symlink there is replaced, not followed)."""
    path = Path(path).absolute()
    return Path(os.path.realpath(path.parent)) / path.name


def _nearest_existing(path: Path) -> Path:
    # os.path's tests, unlike Path's, answer False to any error (a name too long, say).
    existing = _located(path).parent
    while not os.path.exists(existing) and existing != existing.parent:
        existing = existing.parent
    return existing


def check_input(source: Path) -> None:
    """Refuse an input Blender cannot open as a scene, saying why and what to do."""
    if source.suffix.lower() != ".blend":
        raise UsageError(f"{source} is not a .blend file: give a Blender scene to bake")
    if source.is_dir():
        raise UsageError(f"{source} is a folder, not a .blend file: give the scene inside it")
    if not source.is_file():
        raise UsageError(f"{source} does not exist: check the path")
    length = len(os.fsencode(os.path.abspath(source)))
    if length >= BLENDER_PATH_MAX:
        raise UsageError(f"{source} is {length} bytes long as a full path, over Blender's {BLENDER_PATH_MAX}-byte "
                         "limit, so Blender cannot open it: move it (or rename a folder above it) so its "
                         "path is shorter")
    try:
        with open(source, "rb"):
            pass
    except OSError as error:
        raise UsageError(f"{source} cannot be read ({error.strerror}): give yourself read permission "
                         "(chmod u+r), or bake a copy you can read") from None


def check_output(output: Output) -> None:
    """Refuse an output that is a folder, too long a name or path, or not writable."""
    path = output.path
    if Path(path).absolute().name in ("", ".."):
        raise UsageError(f"{output} is a folder: name a file in it, e.g. {path / _example(output)}")
    existing = _nearest_existing(path)
    name_max, path_max = _limits(existing) if os.path.isdir(existing) else (255, None)
    absolute = _located(path)
    for part in absolute.relative_to(existing).parts:
        if len(os.fsencode(part)) > name_max:
            raise UsageError(f"{output}: the name {part[:24]}… is {len(os.fsencode(part))} bytes, over this "
                             f"file system's {name_max}-byte limit for a name: give a shorter one")
    if os.path.isdir(path):
        raise UsageError(f"{output} is a folder: name a file in it, e.g. {path / _example(output)}")
    length = len(os.fsencode(absolute))
    longest = max(length, len(os.fsencode(absolute.parent)) + 1 + temporary_name_bytes(path))
    how = "" if longest == length else f" (the temporary name Goral writes it under first makes {longest})"
    if output.blend and longest >= BLENDER_PATH_MAX:                    # -o is saved resolved
        raise UsageError(f"{output} is {length} bytes long as a full path{how}, over Blender's "
                         f"{BLENDER_PATH_MAX}-byte limit, so Blender cannot save it: give a path in a folder "
                         "with a shorter path")
    if path_max is not None and longest >= path_max:
        raise UsageError(f"{output} is {length} bytes long as a full path{how}, over this file system's "
                         f"{path_max}-byte limit: give a path in a folder with a shorter path")
    _check_writable(output, existing)


def _example(output: Output) -> str:
    return {"--render": "view.png", "--report": "report.json"}.get(output.flag, "baked.blend")


def _check_writable(output: Output, existing: Path) -> None:
    """Try it: make and drop a scratch file where the output (or its missing folder) would go.

    Permission bits say little as root or on special file systems; a real attempt does.
    """
    if not os.path.isdir(existing):
        raise UsageError(f"cannot write {output.path}: {existing} is a file, not a folder; "
                         "choose a path in a folder you can write to")
    try:
        temporary(existing / "x").unlink()
    except OSError:
        raise UsageError(f"cannot write {output.path}: choose a path in a folder you can write to") from None


def check_outputs(source: Path, outputs: Sequence[Output],
                  folds: Callable[[Path], Folding] = folding) -> None:
    """Refuse, before any work, outputs that cannot be written, or that are the input or
    each other: after symlinks, and as each folder's file system compares names."""
    for output in outputs:
        check_output(output)
    asked: dict[Path, Folding] = {}

    def folds_once(folder: Path) -> Folding:          # one probe per folder
        if folder not in asked:
            asked[folder] = folds(folder)
        return asked[folder]

    scene = identity(source, folds_once)
    seen: dict[tuple, Output] = {}
    for output in outputs:
        key = identity(output.path, folds_once)
        if key == scene:
            through = "" if Path(os.path.abspath(output.path)) == Path(os.path.abspath(source)) \
                else f" {source} (the same file by another name)"
            raise UsageError(f"{output} is the input scene{through}: a bake never writes over its input; "
                             "give the output another path")
        if key in seen:
            raise UsageError(f"{seen[key]} and {output} are the same file: give each output its own path")
        seen[key] = output


def prepare(source: Path, outputs: Sequence[Output]) -> None:
    """Check the outputs (the input is checked first, by check_input); then, all being
    well, sweep their folders of the temporaries that killed bakes left."""
    check_outputs(source, outputs)
    sweep(_located(output.path).parent for output in outputs)
