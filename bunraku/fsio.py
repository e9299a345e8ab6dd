"""Writing outputs: all at once or not at all, and never over what the user did not ask
to replace. Every file and folder the tool writes goes through this module.

The contract, for a destination ``dest``:

- The output is built in a temporary sibling (``.NAME.PID.RANDOM.tmp``, made with the
  user's normal permissions) and moved into place in one step, so a reader or a crash
  never sees half an output at ``dest``.
- Without ``overwrite`` the move fails if anything appeared at ``dest`` meanwhile (the
  check is made at the move itself: ``renameat2(RENAME_NOREPLACE)`` for folders,
  ``link`` for files), raising :class:`OutputExistsError`.
- With ``overwrite`` a file is replaced atomically; a folder is replaced only when every
  file in it is one this tool writes for an output of that kind (``KINDS``), so
  ``--force`` never deletes a user's unrelated files. Folders are swapped with
  ``renameat2(RENAME_EXCHANGE)`` where the OS has it; elsewhere the old folder is moved
  to ``.NAME.old`` first, and the next write to ``dest`` puts it back if a crash came
  between the two renames.
- Temporary siblings left by a killed process are removed by the next write to the same
  destination.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fnmatch
import functools
import json
import os
import secrets
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path

from bunraku.errors import OutputExistsError, UserError

#: Folder kinds: the files (relative POSIX paths, fnmatch patterns) an output of that
#: kind holds. ``None``: a cache of this tool's own, replaced whole.
KINDS: dict[str, tuple[str, ...] | None] = {
    "bundle": ("rig.json", "rig.bin", "textures/*"),
    "cubism": ("*.model3.json", "*.moc3", "*.cdi3.json", "*.physics3.json", "*.pose3.json",
               "motions/*.motion3.json", "*.exp3.json"),
    "stack": ("stack.json", "[0-9][0-9][0-9][0-9].png"),
    "pack": ("manifest.json", "*.npy"),
    "checkpoint": ("*.safetensors", "*.json", "MODEL_CARD.md", "*.csv", "*.pt"),
    "sheets": ("*.png",),
    "cache": None,
}

_RENAME_NOREPLACE = 1
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@functools.lru_cache(maxsize=1)
def _libc_renameat2():
    """libc's ``renameat2``, looked up once; None where the C library lacks it."""
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    return fn


def _renameat2(src: Path, dst: Path, flags: int) -> bool:
    """``renameat2(src, dst, flags)``; False when the OS or file system lacks it."""
    fn = _libc_renameat2()
    if fn is None:
        return False
    if fn(_AT_FDCWD, os.fsencode(src), _AT_FDCWD, os.fsencode(dst), flags) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(dst))


def _old_path(dest: Path) -> Path:
    return dest.with_name(f".{dest.name}.old")


def _tmp_sibling(dest: Path, suffix: str = "") -> Path:
    return dest.with_name(f".{dest.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp{suffix}")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def recover(dest: Path | str) -> None:
    """Undo what a killed write to ``dest`` left: put back a folder moved aside to
    ``.NAME.old`` when ``dest`` is missing (else drop the stale copy), and remove
    temporary siblings of processes that no longer run."""
    dest = Path(dest)
    parent = dest.parent if str(dest.parent) else Path(".")
    if not parent.is_dir():
        return
    old = _old_path(dest)
    if os.path.lexists(old):
        if not os.path.lexists(dest):
            os.rename(old, dest)
        elif old.is_dir() and not old.is_symlink():
            shutil.rmtree(old, ignore_errors=True)
    prefix = f".{dest.name}."
    for p in parent.iterdir():
        n = p.name
        if not (n.startswith(prefix) and ".tmp" in n[len(prefix):]):
            continue
        pid = n[len(prefix):].split(".", 1)[0]
        if pid.isdigit() and not _pid_alive(int(pid)):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)


def foreign_files(folder: Path, kind: str) -> list[str]:
    """The files under ``folder`` (relative POSIX paths, sorted) that an output of
    ``kind`` does not hold: anything a ``--force`` replace would delete that this tool
    did not write. Symbolic links always count as foreign."""
    patterns = KINDS[kind]
    if patterns is None:
        return []
    named: set[str] = set()
    if kind == "bundle":
        named = _bundle_textures(folder)
    elif kind == "cubism":
        named = _model3_files(folder)
    out = []
    for root, dirs, files in os.walk(folder):
        r = Path(root)
        for d in list(dirs):
            if (r / d).is_symlink():
                out.append((r / d).relative_to(folder).as_posix())
                dirs.remove(d)
        for f in files:
            p = r / f
            rel = p.relative_to(folder).as_posix()
            if p.is_symlink() or not (rel in named or any(fnmatch.fnmatchcase(rel, pat) for pat in patterns)):
                out.append(rel)
    return sorted(out)


def _bundle_textures(folder: Path) -> set[str]:
    """The texture paths a bundle's rig.json names (empty when it has none or is unreadable)."""
    try:
        doc = json.loads((folder / "rig.json").read_text(encoding="utf-8"))
        return {l["texture"] for l in doc.get("layers", []) if isinstance(l, dict) and isinstance(l.get("texture"), str)}
    except (OSError, ValueError, AttributeError, RecursionError):
        return set()


def _model3_files(folder: Path) -> set[str]:
    """The files the model3.json files in ``folder`` name (textures, moc, physics ...)."""
    out: set[str] = set()

    def strings(x):
        if isinstance(x, str):
            yield x
        elif isinstance(x, dict):
            for v in x.values():
                yield from strings(v)
        elif isinstance(x, list):
            for v in x:
                yield from strings(v)

    for m in folder.glob("*.model3.json"):
        try:
            refs = json.loads(m.read_text(encoding="utf-8")).get("FileReferences", {})
        except (OSError, ValueError, AttributeError, RecursionError):
            continue
        out.update(s for s in strings(refs) if not s.startswith("/") and ".." not in s.split("/"))
    return out


def check_output(dest: Path | str, overwrite: bool = False, kind: str | None = None) -> Path:
    """Refuse early (before any work) an output that exists without ``overwrite``, or
    that cannot be replaced with it: a folder where a file is expected or the reverse,
    or a folder holding files this tool did not write for ``kind``. The same checks are
    made again at the moment of the write. ``kind``: a key of ``KINDS`` for a folder
    output, ``None`` for a file."""
    dest = Path(dest)
    recover(dest)
    if not os.path.lexists(dest):
        return dest
    if not overwrite:
        raise OutputExistsError(dest)
    _check_replaceable(dest, kind)
    return dest


def _check_replaceable(dest: Path, kind: str | None) -> None:
    if kind is None:
        if dest.is_dir() and not dest.is_symlink():
            raise UserError(f"{dest}: is a folder; give a file name")
        return
    if dest.is_symlink() or not dest.is_dir():
        raise UserError(f"{dest}: exists and is not a folder")
    foreign = foreign_files(dest, kind)
    if foreign:
        more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
        raise UserError(f"{dest}: holds files this tool did not write ({foreign[0]}{more}); "
                        f"--force replaces only a previous {kind} output: empty the folder or choose another")


@contextlib.contextmanager
def atomic_dir(dest: Path | str, overwrite: bool = False, kind: str = "bundle") -> Iterator[Path]:
    """Build a folder output: yields an empty temporary folder to fill; on a clean exit
    it becomes ``dest`` in one step (see the module docstring for what ``overwrite``
    may replace); on an exception it is removed and ``dest`` is untouched."""
    dest = Path(dest)
    check_output(dest, overwrite, kind)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_sibling(dest)
    tmp.mkdir(mode=0o777 & ~_umask())
    try:
        yield tmp
        _commit_dir(tmp, dest, overwrite, kind)
    finally:
        if tmp.is_dir() and not tmp.is_symlink():
            shutil.rmtree(tmp, ignore_errors=True)


def _commit_dir(tmp: Path, dest: Path, overwrite: bool, kind: str) -> None:
    if not os.path.lexists(dest):
        try:
            if _renameat2(tmp, dest, _RENAME_NOREPLACE):
                return
        except FileExistsError:
            if not overwrite:
                raise OutputExistsError(dest) from None
        else:
            if not os.path.lexists(dest):
                os.rename(tmp, dest)
                return
            if not overwrite:
                raise OutputExistsError(dest)
    if not overwrite:
        raise OutputExistsError(dest)
    _check_replaceable(dest, kind)
    if _renameat2(tmp, dest, _RENAME_EXCHANGE):
        return  # tmp now holds the old folder; the caller's cleanup removes it
    old = _old_path(dest)
    os.rename(dest, old)
    os.rename(tmp, dest)
    shutil.rmtree(old, ignore_errors=True)


def write_tree(files: dict[str, bytes], dest: Path | str, overwrite: bool = False, kind: str = "bundle") -> Path:
    """Write {relative POSIX path: bytes} as the folder ``dest``, all at once or not at all."""
    dest = Path(dest)
    with atomic_dir(dest, overwrite, kind) as tmp:
        for rel, data in files.items():
            f = tmp / rel
            f.parent.mkdir(parents=True, exist_ok=True)
            f.write_bytes(data)
    return dest


@contextlib.contextmanager
def atomic_file(dest: Path | str, overwrite: bool = False) -> Iterator[Path]:
    """Write a file output: yields a temporary path in ``dest``'s folder with ``dest``'s
    suffix (writers that choose a format by extension still work); on a clean exit it
    becomes ``dest`` in one step, failing with :class:`OutputExistsError` if ``dest``
    exists and ``overwrite`` is off, even if it appeared while the output was built."""
    dest = Path(dest)
    check_output(dest, overwrite, None)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_sibling(dest, dest.suffix)
    try:
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(f"{tmp}: the writer made no file")
        os.chmod(tmp, 0o666 & ~_umask())
        if overwrite:
            _check_replaceable(dest, None)
            os.replace(tmp, dest)
            return
        try:
            os.link(tmp, dest)
        except FileExistsError:
            raise OutputExistsError(dest) from None
        except OSError as e:  # a file system without hard links
            if e.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EXDEV):
                raise
            if not _renameat2(tmp, dest, _RENAME_NOREPLACE):
                if os.path.lexists(dest):
                    raise OutputExistsError(dest) from None
                os.rename(tmp, dest)
    finally:
        tmp.unlink(missing_ok=True)


def write_file(dest: Path | str, data: bytes | Callable[[Path], None], overwrite: bool = False) -> Path:
    """Write ``data`` (bytes, or a function that writes the file at the path it is given)
    to ``dest`` atomically (see :func:`atomic_file`)."""
    dest = Path(dest)
    with atomic_file(dest, overwrite) as tmp:
        if callable(data):
            data(tmp)
        else:
            tmp.write_bytes(data)
    return dest
