"""``bunraku export``: the three formats, --force, one-line errors."""

from __future__ import annotations

from bunraku.cli import main
from bunraku.example import example_bundle_path


def test_cli_formats(tmp_path, capsys):
    bundle = str(example_bundle_path())
    out = tmp_path / "model"
    assert main(["export", bundle, "--to", "cubism", "-o", str(out), "--verify", "20"]) == 0
    text = capsys.readouterr().out
    assert "official Cubism Core: moc3 version 1, 25 drawables" in text
    assert "random x20: max vertex error 0.0" in text
    assert (out / "example.moc3").is_file() and (out / "example.model3.json").is_file()
    assert main(["export", bundle, "--to", "cubism", "-o", str(out)]) == 2
    assert "already exists (pass --force" in capsys.readouterr().err
    assert main(["export", bundle, "--to", "cubism", "-o", str(out), "--force", "--name", "mika"]) == 0
    assert (out / "mika.moc3").is_file() and not (out / "example.moc3").exists()
    assert main(["export", bundle, "--to", "inochi2d", "-o", str(tmp_path)]) == 0
    assert main(["export", bundle, "--to", "psd", "-o", str(tmp_path)]) == 0
    assert (tmp_path / "example.inp").is_file() and (tmp_path / "example.psd").is_file()
    assert main(["export", bundle, "--to", "psd", "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "example.psd: already exists" in err


def test_cli_bad_bundle(tmp_path, capsys):
    assert main(["export", str(tmp_path / "none.bunraku"), "--to", "cubism", "-o", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bunraku: error:") and err.count("\n") == 1
