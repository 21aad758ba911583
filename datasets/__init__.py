"""Frame-level interaction logs: schema and validation, CSV input/output, synthetic users.

* :func:`validate_frames` / :class:`SchemaError` -- the log schema of :mod:`datasets.schema`;
* :func:`read_frames` / :func:`write_frames` -- CSV files (:mod:`datasets.io`);
* :mod:`datasets.synthetic` -- frame logs sampled from the OPTIMo DBN (:func:`sample_user`,
  :func:`sample_cohort`);
* :mod:`datasets.reputation` -- supervisors whose trust follows another process
  (:func:`sample_reputation_user`, :func:`sample_reputation_cohort`);
* :mod:`datasets.hybrid_vr` -- the public hybrid trust-dynamics data (:func:`read_hybrid_trust`);
* :func:`read_log` -- either format, told apart by shape (:mod:`datasets.formats`).
"""

from . import hybrid_vr, reputation, synthetic
from .formats import read_log
from .hybrid_vr import HybridTrustData, read_hybrid_trust, read_hybrid_vr
from .io import read_frames, write_frames
from .reputation import ReputationParams, sample_reputation_cohort, sample_reputation_user
from .schema import SchemaError, validate_frames
from .synthetic import SyntheticUser, sample_cohort, sample_user

__all__ = ["HybridTrustData", "ReputationParams", "SchemaError", "SyntheticUser", "hybrid_vr",
           "read_frames", "read_hybrid_trust", "read_hybrid_vr", "read_log", "reputation",
           "sample_cohort", "sample_reputation_cohort", "sample_reputation_user", "sample_user",
           "synthetic", "validate_frames", "write_frames"]
