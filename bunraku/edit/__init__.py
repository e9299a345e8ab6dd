"""Stage 3: re-texture layers and keep the rig byte for byte (``bunraku edit``, paper §3.4, §4.6)."""

from bunraku.edit.select import select_layers
from bunraku.edit.verify import EditVerificationError, VerifyReport, verify_edit

__all__ = ["EditVerificationError", "VerifyReport", "select_layers", "verify_edit"]
