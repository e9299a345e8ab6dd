"""The learned CPU decomposer (segmentation network trained on renders of real rigs)."""

from bunraku.decompose.learned.infer import LearnedDecomposer, shipped_weights

__all__ = ["LearnedDecomposer", "shipped_weights"]
