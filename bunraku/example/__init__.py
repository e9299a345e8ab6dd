"""The built-in example character (drawn by code; Apache-2.0 like the rest of Bunraku)."""

from bunraku.example.files import example_bundle_path, example_flat_png_path, example_psd_path, write_example_files
from bunraku.example.rig import build_example_rig

__all__ = ["build_example_rig", "example_bundle_path", "example_flat_png_path", "example_psd_path", "write_example_files"]
