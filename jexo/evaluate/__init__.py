"""jexo.evaluate: how well a trained controller does on subjects it never saw.

``evaluate(run_dir, dataset)`` -> the metric dict (keys: :mod:`jexo.evaluate.run`);
``command_response(run_dir, dataset)`` -> how the reference answers each therapist
override (keys: docs/evaluation.md). One module per job:

- ``controller``: what counts as a controller, the step config it is evaluated with;
- ``predict``: the controller over many windows in fixed-size jitted chunks;
- ``metrics`` / ``accuracy``: errors, R², coverage, NLL; the accuracy dict;
- ``walking``: the held-out level walking a sweep runs on; ``reference``: a trained
  controller as ``reference_fn(command)``; ``response``: what one reference does to the
  gait; ``sweep``: every override swept, the measurement; ``goals``: what it should reach;
- ``subjects``: the sidecars' facts per subject; ``per_subject``: accuracy per subject;
  ``holdout``: a calibrated controller's calibration windows are never test data;
- ``tables`` / ``plots``: text and figures; ``run``: :func:`evaluate`, all of it.
"""

from jexo.evaluate.accuracy import PAPER as PAPER
from jexo.evaluate.accuracy import STEP_FEATURES as STEP_FEATURES
from jexo.evaluate.accuracy import summarize as summarize
from jexo.evaluate.controller import evaluation_step_config as evaluation_step_config
from jexo.evaluate.controller import params_and_meta as params_and_meta
from jexo.evaluate.goals import GOALS as GOALS
from jexo.evaluate.predict import predict as predict
from jexo.evaluate.predict import predict_feature_gaussian as predict_feature_gaussian
from jexo.evaluate.reference import controller_reference as controller_reference
from jexo.evaluate.run import evaluate as evaluate
from jexo.evaluate.subjects import Subject as Subject
from jexo.evaluate.subjects import segment_lengths_from_logs as segment_lengths_from_logs
from jexo.evaluate.subjects import subjects_from_logs as subjects_from_logs
from jexo.evaluate.sweep import command_response as command_response
from jexo.evaluate.sweep import command_response_by_speed as command_response_by_speed
from jexo.evaluate.sweep import measure as measure
from jexo.evaluate.tables import format_command_response_rows as format_command_response_rows
from jexo.evaluate.tables import format_command_response_table as format_command_response_table
from jexo.evaluate.tables import format_per_subject_table as format_per_subject_table
from jexo.evaluate.tables import format_table as format_table
from jexo.evaluate.walking import Walking as Walking
from jexo.evaluate.walking import level_walking as level_walking

__all__ = [
    "GOALS",
    "PAPER",
    "STEP_FEATURES",
    "Subject",
    "Walking",
    "command_response",
    "command_response_by_speed",
    "controller_reference",
    "evaluate",
    "evaluation_step_config",
    "format_command_response_rows",
    "format_command_response_table",
    "format_per_subject_table",
    "format_table",
    "level_walking",
    "measure",
    "params_and_meta",
    "predict",
    "predict_feature_gaussian",
    "segment_lengths_from_logs",
    "subjects_from_logs",
    "summarize",
]
