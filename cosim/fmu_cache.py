"""Unpacked FMUs: one private, content-addressed folder per FMU, reused across runs.

An FMU is a zip archive whose shared library is loaded into this process; unpacking it
into a shared, predictable folder in /tmp would let another user swap the library in
between. So the unpacked copies live in the user's own cache (``$COSIM_FMU_CACHE/unpacked``
when that is set, else ``<platformdirs user cache>/cosim/unpacked``), which must be owned by
the user and writable by nobody else (checked every time), under the SHA-256 of the
archive: a changed FMU is a new entry, an entry is only used once completely unpacked
(renamed into place atomically, with a marker file). Entries unused for `MAX_AGE_DAYS`
are removed when a new one is made, and at most `MAX_ENTRIES` are kept.

An [agents] block resolves the same FMU for every agent, so what only depends on the
file is remembered per process: the unpacked folder and the parsed modelDescription.xml
by the file's identity (path, size, modification time, inode — a replaced or rewritten
FMU is read again), and a built-in model's FMU path by the stat of every source file it
is built from (an edited model.c or model.toml is built again).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import stat
import tempfile
import time
import zipfile
from pathlib import Path

from .errors import BadInput

MAX_AGE_DAYS = 30
MAX_ENTRIES = 200
MARKER = ".cosim-unpacked"


def cache_root() -> Path:
    base = os.environ.get("COSIM_FMU_CACHE")
    if base:
        return Path(base) / "unpacked"
    import platformdirs
    return Path(platformdirs.user_cache_dir("cosim")) / "unpacked"


def _private_dir(path: Path) -> None:
    """Create `path` (mode 0700) or check an existing one: a directory of ours that
    nobody else can write."""
    path.mkdir(parents=True, exist_ok=True, mode=0o700)
    st = path.lstat()
    if not stat.S_ISDIR(st.st_mode):
        raise BadInput(f"FMU cache {path}: not a directory (a symbolic link?); remove it")
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        raise BadInput(f"FMU cache {path}: owned by another user (uid {st.st_uid}); refusing to "
                       "load FMU binaries from it; set COSIM_FMU_CACHE to a folder of your own")
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise BadInput(f"FMU cache {path}: writable by other users (mode {stat.filemode(st.st_mode)}); "
                       f"refusing to load FMU binaries from it; run chmod go-w {path}")


def file_key(path: Path) -> tuple:
    """What identifies a file's content without reading it: a rewrite changes the size or
    the modification time, a replacement (rename over it) the inode."""
    st = os.stat(path)
    return (str(path), st.st_size, st.st_mtime_ns, st.st_ino, st.st_dev)


class _FileMemo:
    """Per-process results of a function of a file's content, by `file_key`."""

    def __init__(self, limit: int = 256):
        self.limit, self.values = limit, {}

    def get(self, key, make):
        if key in self.values:
            return self.values[key]
        if len(self.values) >= self.limit:
            self.values.clear()
        value = self.values[key] = make()
        return value


_UNPACKED = _FileMemo()
_DESCRIPTIONS = _FileMemo()
_BUILTINS = _FileMemo()


def unpacked(fmu: Path, where: str) -> Path:
    """The folder holding the unpacked `fmu`, unpacking it on first use."""
    try:
        key = file_key(fmu)
    except OSError as exc:
        raise BadInput(f"{where} = {str(fmu)!r}: cannot read the FMU: {exc.strerror}") from None
    root = cache_root()
    _private_dir(root)              # every time: the folder's owner and mode may change
    target = _UNPACKED.get((key, str(root)), lambda: _unpack(fmu, root, where))
    if not (target / MARKER).is_file():         # removed since (cleanup by another run)
        _UNPACKED.values.pop((key, str(root)), None)
        target = _UNPACKED.get((key, str(root)), lambda: _unpack(fmu, root, where))
    return target


def _unpack(fmu: Path, root: Path, where: str) -> Path:
    try:
        digest = _sha256(fmu)
    except OSError as exc:
        raise BadInput(f"{where} = {str(fmu)!r}: cannot read the FMU: {exc.strerror}") from None
    target = root / f"{digest[:32]}"
    if (target / MARKER).is_file():
        os.utime(target)            # last use, for the cleanup
        return target
    tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=root))
    try:
        with zipfile.ZipFile(fmu) as z:
            z.extractall(tmp)       # member names with '..' or absolute paths are sanitized
        (tmp / MARKER).write_text(f"{fmu}\n{digest}\n")
    except (zipfile.BadZipFile, OSError) as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise BadInput(f"{where} = {str(fmu)!r}: not a valid FMU (zip): {exc}") from None
    if target.exists():             # a partial leftover of a killed run
        shutil.rmtree(target, ignore_errors=True)
    try:
        tmp.rename(target)
    except OSError:                 # another process unpacked it first
        shutil.rmtree(tmp, ignore_errors=True)
    cleanup(root)
    return target


def model_description(fmu: Path):
    """fmpy's parsed modelDescription.xml of an FMU; fmpy's exceptions pass through. Each
    call gets its own description object and interface objects (a plant's flags may be
    changed, e.g. canGetAndSetFMUstate); the variables, parsed once per file, are shared
    and read-only."""
    import copy
    from fmpy import read_model_description
    md = copy.copy(_DESCRIPTIONS.get(file_key(fmu), lambda: read_model_description(str(fmu), validate=False)))
    for part in ("coSimulation", "modelExchange", "scheduledExecution", "defaultExperiment"):
        if getattr(md, part, None) is not None:
            setattr(md, part, copy.copy(getattr(md, part)))
    return md


def builtin_fmu(ref: str, fmi_version: int) -> Path:
    """`cosim.build.builtin_fmu(ref, fmi_version)`, remembered while every file it is built
    from (the model's folder, the FMI glue, the generator) and the cache settings are
    unchanged and the built FMU is still there."""
    from . import build
    key = (ref, fmi_version, _build_inputs(ref))
    path = _BUILTINS.get(key, lambda: Path(build.builtin_fmu(ref, fmi_version)))
    if not path.is_file():
        _BUILTINS.values.pop(key, None)
        path = _BUILTINS.get(key, lambda: Path(build.builtin_fmu(ref, fmi_version)))
    return path


def _build_inputs(ref: str) -> tuple:
    """The stat of every file a built-in model's FMU depends on, and the settings that
    choose where it comes from."""
    from . import build, models_builtin
    root = build.sources_dir()
    model = build.parse_model_ref(ref)[0]
    stats = [tuple(os.environ.get(k) for k in (build.ENV_SOURCES, build.ENV_CACHE, build.ENV_PREBUILT))]
    for folder in (root / model, root / "glue"):
        for base, dirs, files in os.walk(folder):
            dirs.sort()
            for name in sorted(files):
                stats.append(file_key(os.path.join(base, name)))
    stats += [file_key(Path(build.__file__)), file_key(Path(models_builtin.__file__))]
    return tuple(stats)


def cleanup(root: Path | None = None, max_age_days: float = MAX_AGE_DAYS,
            max_entries: int = MAX_ENTRIES) -> list[Path]:
    """Remove entries unused for max_age_days, then the least recently used beyond
    max_entries, and unpack leftovers older than an hour. Returns what was removed."""
    root = root or cache_root()
    if not root.is_dir():
        return []
    now = time.time()
    entries, removed = [], []
    for p in root.iterdir():
        try:
            age = now - p.stat().st_mtime
        except OSError:
            continue
        if p.name.startswith(".tmp-"):
            if age > 3600:
                removed.append(p)
        elif age > max_age_days * 86400:
            removed.append(p)
        else:
            entries.append((age, p))
    entries.sort()
    removed += [p for _, p in entries[max_entries:]]
    for p in removed:
        shutil.rmtree(p, ignore_errors=True)
    return removed


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


__all__ = ["unpacked", "cleanup", "cache_root", "model_description", "builtin_fmu", "file_key"]
