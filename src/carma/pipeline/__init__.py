"""The CARMA pipeline: detector, prompt building, reasoner, grounding, Memory, output files."""

from carma.pipeline.run import Pipeline, RunResult, run_pipeline

__all__ = ["Pipeline", "RunResult", "run_pipeline"]
