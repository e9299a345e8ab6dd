"""Live2D-Bench: the paper's benchmark metrics (App. "Benchmark")."""

from bunraku.bench.stage1 import Stage1Scores, aggregate_stage1, score_stage1

__all__ = ["Stage1Scores", "aggregate_stage1", "score_stage1"]
