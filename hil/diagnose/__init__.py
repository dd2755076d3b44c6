"""Sim-to-real gap diagnosis: where the gap lies, which unmodelled effect causes it beyond a weight
refit, and how far it shrinks on data that took no part in any choice.

1. Replay the recorded input through the nominal simulator (``hil.physics``, the chain
   ``firmware_sim`` runs) and form the residual.
2. Where (``where.py``): segments ranked by their share, their regime, the spectrum against the
   noise floor, the cross-correlation with ``u`` and its rate.
3. Which (``fit.py``, ``search.py``): every candidate is a re-identification, the PI weights and
   the effect fitted jointly on the fit samples; choices are made on select samples only
   (``roles.py``), by what it takes to pay there (``pays.py``).
4. How far (``diagnosis.py``, ``result.py``): report-data RMS before and after, each accepted
   effect's own contribution, the augmented model.
"""

from hil.diagnose.diagnosis import diagnose
from hil.diagnose.fit import CANDIDATES
from hil.diagnose.result import Diagnosis
from hil.errors import DiagnosisError

__all__ = ["CANDIDATES", "Diagnosis", "DiagnosisError", "diagnose"]
