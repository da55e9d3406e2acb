"""Synthetic gait: virtual subjects walking on level ground, ramps and stairs, as X2 logs.

Pipeline of the generator (one module each): :mod:`subjects` (cohort and personal style)
-> :mod:`terrain` (segments of a trial) -> :mod:`norms` (how steps depend on speed and
terrain) -> :mod:`plan` (footholds and stride intents) -> :mod:`foot`, :mod:`gait` (foot
rockers, swing paths, pelvis, inverse kinematics) -> :mod:`intent` (the wearer's intended
joint trajectories, :func:`intended_gait`) -> :mod:`sensors` (what the X2 logs) ->
:mod:`generate` (cohorts of trials written with :func:`jexo.data.log.write_trial`).
:mod:`realism` compares generated walking with real recordings.
"""

from jexo.data.synthetic.generate import generate_cohort as generate_cohort
from jexo.data.synthetic.intent import intended_gait as intended_gait
from jexo.data.synthetic.subjects import Subject as Subject
from jexo.data.synthetic.subjects import make_subject as make_subject
from jexo.data.synthetic.subjects import sample_subjects as sample_subjects
from jexo.data.synthetic.terrain import LEVEL as LEVEL
from jexo.data.synthetic.terrain import Segment as Segment
from jexo.data.synthetic.terrain import Terrain as Terrain
from jexo.data.synthetic.terrain import ramp as ramp
from jexo.data.synthetic.terrain import stairs as stairs

__all__ = ["LEVEL", "Segment", "Subject", "Terrain", "generate_cohort", "intended_gait",
           "make_subject", "ramp", "sample_subjects", "stairs"]
