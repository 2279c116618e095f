"""The CARMA pipeline: detector, prompt building, reasoner, grounding, Memory, output files."""

from carma.pipeline.outdir import OutputFolder
from carma.pipeline.run import Pipeline, PromptRecord, RunResult, run_pipeline

__all__ = ["OutputFolder", "Pipeline", "PromptRecord", "RunResult", "run_pipeline"]
