"""Atomic file writes (a temp file in the destination folder, then ``os.replace``) and the
names that may become part of an output path.

A temporary file or folder is named ``.NAME.tmp-PID-XXXX`` after the destination ``NAME`` and the
process that writes it, so that a writer killed mid-write (SIGKILL: no clean-up runs) leaves a
temporary that the next write of ``NAME`` recognises as stale (its process is gone) and removes.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import secrets
import shutil
import tempfile
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import IO

#: A name that may become one component of an output path: letters, digits, ``-``, ``_``, ``.``.
SAFE_NAME = re.compile(r"[A-Za-z0-9_.-]{1,100}")
#: Names a file system keeps for itself (``.`` and ``..``) or a Windows one (devices).
RESERVED_NAMES = frozenset({".", "..", "con", "prn", "aux", "nul",
                            *(f"com{k}" for k in range(1, 10)),
                            *(f"lpt{k}" for k in range(1, 10))})


def unsafe_name(name: str) -> str:
    """Why ``name`` cannot be one component of an output path, or "" when it can.

    A safe name is 1 to 100 letters, digits, ``-``, ``_`` and ``.``, and not ``.``, ``..`` or a
    reserved device name (``con``, ``nul``, ``com1``, ...), so that it names one folder inside
    the output directory and nothing else.
    """
    if not isinstance(name, str) or not SAFE_NAME.fullmatch(name):
        return ("must be 1 to 100 letters, digits, '-', '_' or '.' (it becomes a folder name), "
                f"got {name!r}")
    if name.lower().split(".")[0] in RESERVED_NAMES or name in RESERVED_NAMES:
        return f"{name!r} is a reserved name, not a folder of its own"
    return ""


def safe_stem(stem: str) -> str:
    """``stem`` (e.g. a file's name) made a safe name: other characters become ``_``."""
    out = re.sub(r"[^A-Za-z0-9_.-]", "_", stem)[:100]
    return out if not unsafe_name(out) else "scenario"


def input_problem(path: str | os.PathLike[str], max_bytes: int) -> str:
    """Why ``path`` cannot be read as an input file, or "" when it can: it must exist and be a
    regular file (not a folder, a device such as /dev/zero, or a pipe) of at most ``max_bytes``.
    """
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        return "no such file"
    except OSError as exc:
        return f"cannot be read ({exc.strerror})"
    if p.is_dir():
        return "is a folder, not a file"
    if not p.is_file():
        return "is not a regular file"
    if st.st_size > max_bytes:
        return f"is {st.st_size / 2**20:.0f} MiB; uavarm reads files of at most " \
               f"{max_bytes / 2**20:.0f} MiB"
    return ""


#: This process's token in the names of its temporaries: with its PID, what a stale
#: temporary must carry to be removed (a file that merely looks like ``.NAME.tmp-PID-...`` is
#: somebody else's and stays)
_TOKEN = secrets.token_hex(8)


def process_token() -> str:
    """This process's token (16 hexadecimal digits) in the names of its temporaries."""
    return _TOKEN


def temporary_prefix(path: str | os.PathLike[str]) -> str:
    """The name prefix of this process's temporaries for ``path``: ``.NAME.tmp-PID-TOKEN-``."""
    return f".{Path(path).name}.tmp-{os.getpid()}-{_TOKEN}-"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def remove_stale_temporaries(path: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporaries of ``path`` (files or folders beside it named
    ``.NAME.tmp-PID-TOKEN-*``, as :func:`temporary_prefix` makes them) whose writing process
    no longer runs; returns what was removed. Those of running processes (a concurrent
    writer), and anything not named so (a user's own file), are left alone."""
    path = Path(path)
    pattern = re.compile(rf"\.{re.escape(path.name)}\.tmp-(\d+)-[0-9a-f]{{16}}-")
    removed = []
    try:
        entries = list(path.parent.iterdir())
    except OSError:
        return removed
    for entry in entries:
        m = pattern.match(entry.name)
        if m is None or _alive(int(m.group(1))):
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry, ignore_errors=True)
        else:
            entry.unlink(missing_ok=True)
        removed.append(entry)
    return removed


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w") -> Iterator[IO]:
    """Open a temporary file beside ``path``; on a clean exit it replaces ``path`` whole.

    Readers see the old file or the new one, never half. ``mode`` is ``"w"`` (UTF-8 text) or
    ``"wb"``.

    Raises
    ------
    OSError
        When the folder does not exist or is not writable (the temporary file is removed).
    """
    path = Path(path)
    remove_stale_temporaries(path)
    fd, tmp = tempfile.mkstemp(prefix=temporary_prefix(path), suffix=".tmp", dir=path.parent)
    try:
        kwargs = {} if "b" in mode else {"encoding": "utf-8"}
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` to ``path`` atomically (:func:`atomic_open`) and return the path."""
    with atomic_open(path, "w") as fh:
        fh.write(text)
    return Path(path)


# ------------------------------------------------------------------ environment overrides
#: The environment variables uavarm reads, all here: each overrides a default that a setting
#: also gives explicitly (the setting wins where it is given).
ENVIRONMENT = {
    "UAVARM_CACHE": "the folder of the cached plans and compiled MPC solvers "
                    "(default ~/.cache/uavarm; MpcSettings.cache for the MPC's)",
    "UAVARM_MPC_CODEGEN": "off: the MPC's codegen='auto' runs on CasADi's virtual machine "
                          "instead of compiled C (MpcSettings.codegen='on' compiles anyway)",
}


def cache_root() -> Path:
    """The cache folder: ``$UAVARM_CACHE``, else ``~/.cache/uavarm``."""
    env = os.environ.get("UAVARM_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "uavarm"


def codegen_turned_off() -> bool:
    """Whether ``$UAVARM_MPC_CODEGEN`` is ``off`` (the automatic MPC codegen then stays off)."""
    return os.environ.get("UAVARM_MPC_CODEGEN", "").lower() == "off"


def read_toml(text: str, max_depth: int) -> dict:
    """Parse TOML ``text`` whose tables and arrays nest at most ``max_depth`` deep.

    Raises
    ------
    ValueError
        One line: the parser's own error, an integer of more digits than Python converts, or
        a nesting deeper than ``max_depth`` (also one too deep for the parser itself).
    """
    try:
        raw = tomllib.loads(text)
    except RecursionError:
        raise ValueError(f"values nested deeper than {max_depth} levels") from None
    except ValueError as exc:  # TOMLDecodeError, or an integer of over 4300 digits
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if "integer string conversion" in first:
            first = "an integer of more than 4300 digits"
        raise ValueError(first) from None

    def depth(v) -> int:
        if isinstance(v, dict):
            return 1 + max((depth(x) for x in v.values()), default=0)
        if isinstance(v, list):
            return 1 + max((depth(x) for x in v), default=0)
        return 0

    if depth(raw) > max_depth + 1:  # the document itself is one table
        raise ValueError(f"values nested deeper than {max_depth} levels")
    return raw


# ------------------------------------------------------------------ files this user's uavarm wrote
def _written_record(path: str | os.PathLike[str]) -> Path:
    key = hashlib.sha256(str(Path(path).resolve()).encode()).hexdigest()[:32]
    return cache_root() / "written" / f"{key}.sha256"


def record_written(path: str | os.PathLike[str]) -> None:
    """Record, in this user's cache, the SHA-256 of the file ``path`` as written here now.

    For files that are later loaded in a way that can run code (a pickled checkpoint): only
    one whose bytes this user's uavarm recorded at this very path is loaded again
    (:func:`written_here`). A record that cannot be written leaves the file unloadable, never
    trusted."""
    rec = _written_record(path)
    try:
        rec.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
        write_text_atomic(rec, digest + "\n")
    except OSError:
        pass


def written_here(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` holds the bytes that :func:`record_written` recorded for it."""
    try:
        want = _written_record(path).read_text(encoding="ascii").strip()
        return hashlib.sha256(Path(path).read_bytes()).hexdigest() == want
    except (OSError, UnicodeDecodeError):
        return False
