"""The CARMA pipeline: detector, prompt building, reasoner, grounding, Memory, output files."""

from carma.pipeline.run import Pipeline, PromptRecord, RunResult, prepare_out, run_pipeline

__all__ = ["Pipeline", "PromptRecord", "RunResult", "prepare_out", "run_pipeline"]
