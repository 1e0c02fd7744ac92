"""Training: the step (:mod:`.step`), the Lightning module (:mod:`.module`), data (:mod:`.data`),
callbacks for logging and checkpoints (:mod:`.callbacks`) and the entry point :func:`train`."""

from dipe.training.run import TrainResult, resolve_resume, train
from dipe.training.step import StepOutput, compute_losses

__all__ = ["StepOutput", "TrainResult", "compute_losses", "resolve_resume", "train"]
