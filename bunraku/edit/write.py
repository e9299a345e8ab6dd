"""Writing an edited bundle: new PNGs for the edited layers only, everything else kept,
verified against the source before anything lands at the output path."""

from __future__ import annotations

import hashlib
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from bunraku.edit.verify import VerifyReport, regular_file, verify_edit
from bunraku.fsio import write_tree
from bunraku.rig import Rig
from bunraku.rig.bundle import BundleError, encode_png, rig_to_files, texture_paths

# The files an edit carries over are held in memory until written: past this many bytes
# (a real bundle's textures are tens of MB; sparse files cost nothing on disk) it refuses.
MAX_CARRIED_BYTES = 512 * 1024 * 1024


def edited_texture_path(index: int, png: bytes) -> str:
    """A new bundle-relative name for layer ``index``'s edited texture; the content hash
    in it makes viewers that cache by URL fetch the new image."""
    return f"textures/{index:04d}-{hashlib.sha256(png).hexdigest()[:12]}.png"


def edited_files(source: Path | str, rig: Rig, textures: dict[int, np.ndarray]) -> dict[str, bytes]:
    """{bundle-relative path: bytes} of ``rig`` (loaded from bundle ``source``) with the
    layers in ``textures`` (index -> new RGBA) re-textured. Untouched layers keep their
    source PNG files byte for byte; files rig.json does not name are left behind. Nothing
    is read through a symbolic link: a texture rig.json names that is (or lies under) a
    link raises BundleError. More than ``MAX_CARRIED_BYTES`` of textures to carry raises
    BundleError."""
    source = Path(source)
    old_paths = texture_paths(source)
    # Every named texture is checked, edited or not: one behind a link refuses the edit
    # even when its layer is re-textured (the source bundle is not what it claims to be).
    named = {p: regular_file(source, p, f"layers[{i}].texture") for i, p in enumerate(old_paths)}
    layers = list(rig.layers)
    paths = list(old_paths)
    pngs: dict[str, bytes] = {}
    for i, tex in textures.items():
        layers[i] = replace(layers[i], texture=tex)
        png = encode_png(tex)
        paths[i] = edited_texture_path(i, png)
        pngs[paths[i]] = png
    new_rig = Rig(rig.canvas, layers, rig.parameters, rig.tracks, rig.meta)
    files = rig_to_files(new_rig, texture_paths=paths)
    # Only what rig.json names is carried over: a file of the user's in the source folder
    # is not part of the rig (and may be a link to anywhere).
    carried = {p: named[p] for p in paths if p not in pngs}
    size = sum(f.stat().st_size for f in carried.values())
    if size > MAX_CARRIED_BYTES:
        raise BundleError(source, f"{size:,} bytes of textures to carry over, above the limit of {MAX_CARRIED_BYTES:,}")
    for p in paths:
        files[p] = pngs[p] if p in pngs else carried[p].read_bytes()
    return files


def write_verified(source: Path | str, files: dict[str, bytes], out: Path | str,
                   edited_layers: set[str], overwrite: bool = False, source_rig: Rig | None = None) -> VerifyReport:
    """Stage ``files`` in a temporary bundle, verify it against ``source`` (``source_rig``:
    the same, already loaded; :func:`bunraku.edit.verify.verify_edit`), and only then
    write it to ``out`` atomically."""
    with tempfile.TemporaryDirectory(prefix="bunraku-edit-") as tmp:
        staged = write_tree(files, Path(tmp) / "staged.bunraku")
        report = verify_edit(source, staged, edited_layers, source_rig)
    write_tree(files, out, overwrite=overwrite, kind="bundle")
    return report
