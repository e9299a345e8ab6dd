"""Writing outputs (``bunraku.fsio``): --force never deletes what the tool did not write,
"never replace without --force" holds at the moment of the write, a killed replace is
recovered, and outputs get the user's normal permissions."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bunraku.cli import main
from bunraku.errors import OutputExistsError, UserError
from bunraku.example import example_bundle_path, example_psd_path
from bunraku.fsio import atomic_dir, atomic_file, check_output, foreign_files, recover, write_file, write_tree
from bunraku.rig import load, save

REPO = Path(__file__).resolve().parents[1]


def _users_folder(path: Path) -> Path:
    path.mkdir()
    (path / "my-thesis.docx").write_bytes(b"four years of work")
    (path / "sub").mkdir()
    (path / "sub" / "photo.jpg").write_bytes(b"\xff\xd8 holiday")
    return path


def _intact(path: Path) -> bool:
    return ((path / "my-thesis.docx").read_bytes() == b"four years of work"
            and (path / "sub" / "photo.jpg").read_bytes() == b"\xff\xd8 holiday")


@pytest.mark.parametrize("argv", [
    ["export", "{bundle}", "--to", "cubism", "-o", "{out}"],
    ["decompose", "{psd}", "-o", "{out}"],
    ["animate", "{bundle}", "-o", "{out}", "--keep-mesh"],
    ["edit", "{bundle}", "-o", "{out}", "--layer", "hair/front", "--hue", "30"],
    ["rig", "{psd}", "-o", "{out}"],
])
def test_force_never_deletes_the_users_files(tmp_path, capsys, argv):
    out = _users_folder(tmp_path / "folder")
    args = [a.format(bundle=example_bundle_path(), psd=example_psd_path(), out=out) for a in argv] + ["--force"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "holds files this tool did not write" in err[0] and "my-thesis.docx" in err[0]
    assert _intact(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["folder"]  # nothing half-written beside it


def test_force_replaces_a_previous_output_of_the_same_kind(tmp_path):
    out = tmp_path / "model"
    assert main(["export", str(example_bundle_path()), "--to", "cubism", "-o", str(out)]) == 0
    first = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert foreign_files(out, "cubism") == []
    assert main(["export", str(example_bundle_path()), "--to", "cubism", "-o", str(out), "--force"]) == 0
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == first
    # a bundle is not a Cubism export, and the reverse
    with pytest.raises(UserError, match="did not write"):
        check_output(out, True, kind="bundle")
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_no_replace_is_checked_when_the_file_is_committed(tmp_path):
    dest = tmp_path / "preview.gif"
    with pytest.raises(OutputExistsError):
        with atomic_file(dest) as tmp:
            tmp.write_bytes(b"ours")
            dest.write_bytes(b"the user's, made during the run")
    assert dest.read_bytes() == b"the user's, made during the run"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["preview.gif"]


def test_no_replace_is_checked_when_the_folder_is_committed(tmp_path):
    dest = tmp_path / "x.bunraku"
    with pytest.raises(OutputExistsError):
        with atomic_dir(dest) as tmp:
            (tmp / "rig.json").write_text("{}")
            _users_folder(dest)
    assert _intact(dest)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.bunraku"]


def test_cli_refuses_a_file_made_during_the_run(tmp_path, capsys, monkeypatch):
    """`rig --preview X.gif` and `export --to inochi2d` used to overwrite a file created
    at their output path while they ran."""
    import bunraku.export.inochi2d as ino

    out = tmp_path / "exp"
    real = ino.inp_bytes

    def slow_user(rig, name):
        data = real(rig, name)
        out.mkdir(exist_ok=True)
        (out / f"{name}.inp").write_bytes(b"made by the user meanwhile")
        return data

    monkeypatch.setattr(ino, "inp_bytes", slow_user)
    assert main(["export", str(example_bundle_path()), "--to", "inochi2d", "-o", str(out)]) == 2
    assert "already exists (pass --force to replace it)" in capsys.readouterr().err
    assert (out / "example.inp").read_bytes() == b"made by the user meanwhile"
    assert sorted(p.name for p in out.iterdir()) == ["example.inp"]


def test_a_folder_moved_aside_by_a_killed_replace_is_put_back(tmp_path):
    dest = tmp_path / "x.bunraku"
    save(load(example_bundle_path()), dest)
    os.rename(dest, tmp_path / ".x.bunraku.old")  # killed between the two renames
    check_output(dest, overwrite=True, kind="bundle")
    assert load(dest).layers
    assert not (tmp_path / ".x.bunraku.old").exists()


def test_temporary_siblings_of_dead_processes_are_removed(tmp_path):
    dest = tmp_path / "out.psd"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True).stdout.strip()
    (tmp_path / f".out.psd.{dead}.abcd1234.tmp.psd").write_bytes(b"x")
    (tmp_path / f".out.psd.{dead}.abcd1234.tmp").mkdir()
    alive = tmp_path / f".out.psd.{os.getpid()}.ffff0000.tmp.psd"
    alive.write_bytes(b"still being written")
    recover(dest)
    assert sorted(p.name for p in tmp_path.iterdir()) == [alive.name]


def test_outputs_get_the_users_permissions(tmp_path):
    mask = os.umask(0o022)
    try:
        d = write_tree({"rig.json": b"{}", "textures/0000.png": b""}, tmp_path / "b.bunraku")
        f = write_file(tmp_path / "f.png", b"x")
    finally:
        os.umask(mask)
    assert d.stat().st_mode & 0o777 == 0o755
    assert (d / "textures").stat().st_mode & 0o777 == 0o755
    assert f.stat().st_mode & 0o777 == 0o644


def test_no_fixed_name_temp_files(tmp_path):
    out = tmp_path / "exp"
    assert main(["export", str(example_bundle_path()), "--to", "inochi2d", "-o", str(out)]) == 0
    (out / ".example.inp.tmp").write_bytes(b"a file of the user's that happens to have this name")
    assert main(["export", str(example_bundle_path()), "--to", "inochi2d", "-o", str(out), "--force"]) == 0
    assert (out / ".example.inp.tmp").read_bytes().startswith(b"a file of the user's")


def test_kill_9_during_a_replace_leaves_a_whole_bundle(tmp_path):
    """A process replacing a bundle is killed at random moments: the destination always
    loads (old or new, never half), and the next write leaves no temporary sibling."""
    dest = tmp_path / "x.bunraku"
    shutil.copytree(example_bundle_path(), dest)
    code = ("import sys; from bunraku.rig import load, save; r = load(sys.argv[1]); "
            "[save(r, sys.argv[2], overwrite=True) for _ in range(1000)]")
    for delay in (0.4, 0.7, 1.0, 1.3):
        p = subprocess.Popen([sys.executable, "-c", code, str(example_bundle_path()), str(dest)], cwd=REPO)
        time.sleep(delay)
        p.send_signal(signal.SIGKILL)
        p.wait()
        recover(dest)
        assert len(load(dest).layers) == 25
    save(load(dest), dest, overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.bunraku"]
