"""Export a Rig to Cubism (.moc3 + model3.json), Inochi2D (.inp) and PSD (see
``docs/export.md``), through one registry: ``EXPORTERS[fmt](rig, out_dir, *, name,
overwrite) -> Exported``, as trimesh registers its exporters."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class Exported:
    """What an exporter wrote: ``files`` {path relative to ``out_dir``: size in bytes},
    ``main`` the file a runtime loads (relative), ``warnings`` for the caller to show,
    ``details`` format-specific names (``"moc3"``: the .moc3 file of a Cubism export)."""

    out_dir: Path
    files: dict[str, int]
    main: str
    warnings: list[str] = field(default_factory=list)
    details: dict[str, str] = field(default_factory=dict)


def _cubism(rig, out_dir: Path, *, name: str, overwrite: bool = False, max_atlases: int | None = None,
            atlas_size: int | None = None) -> Exported:
    """``out_dir`` becomes a Cubism 3 model folder (replaced whole with ``overwrite``,
    if it is a previous Cubism export)."""
    from bunraku.export import atlas
    from bunraku.export.cubism import export_cubism

    res = export_cubism(rig, out_dir, name=name, force=overwrite,
                        max_atlases=atlas.MAX_ATLASES if max_atlases is None else max_atlases,
                        atlas_size=atlas.MAX_ATLAS if atlas_size is None else atlas_size)
    return Exported(Path(out_dir), res.files, res.model3, list(res.warnings), {"moc3": res.moc3})


def _inochi2d(rig, out_dir: Path, *, name: str, overwrite: bool = False) -> Exported:
    """``out_dir/NAME.inp`` (other files in ``out_dir`` are left alone)."""
    from bunraku.export.inochi2d import export_inochi2d

    path = export_inochi2d(rig, Path(out_dir) / f"{name}.inp", force=overwrite, name=name)
    return Exported(Path(out_dir), {path.name: path.stat().st_size}, path.name)


def _psd(rig, out_dir: Path, *, name: str, overwrite: bool = False) -> Exported:
    """``out_dir/NAME.psd`` (other files in ``out_dir`` are left alone)."""
    from bunraku.export.psd import export_psd

    notes: list[str] = []
    path = export_psd(rig, Path(out_dir) / f"{name}.psd", force=overwrite, notes=notes)
    return Exported(Path(out_dir), {path.name: path.stat().st_size}, path.name, notes)


#: format -> exporter ``(rig, out_dir, *, name, overwrite, **options) -> Exported``.
EXPORTERS = {"cubism": _cubism, "inochi2d": _inochi2d, "psd": _psd}
FORMATS = tuple(EXPORTERS)


def export(rig, fmt: str, out_dir: str | Path, *, name: str, overwrite: bool = False, **options) -> Exported:
    """Export ``rig`` as ``fmt`` (a key of ``EXPORTERS``) under ``out_dir``."""
    from bunraku.errors import UserError

    if fmt not in EXPORTERS:
        raise UserError(f"--to {fmt}: unknown format (known: {', '.join(FORMATS)})")
    out = Path(out_dir)
    if fmt != "cubism" and out.exists() and not out.is_dir():
        raise UserError(f"{out}: exists and is not a folder")
    return EXPORTERS[fmt](rig, out, name=name, overwrite=overwrite, **options)
