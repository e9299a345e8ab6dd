"""Input size limits shared by every Stage 1 reader: the tool's one pixel limit."""

from __future__ import annotations

from bunraku.images import MAX_PIXELS, check_size

__all__ = ["MAX_PIXELS", "check_size"]
