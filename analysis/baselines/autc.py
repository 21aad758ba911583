"""AUTC: the area under the trust curve of Desai & Yanco (thesis §5.4.1).

The supervisor's trust-change critiques (-1, 0, +1; ``critique`` column) are summed from the
first frame of the user's log -- the training sessions included, then the test sessions -- up to
and including the frame of each test report; that running sum is the forecast. It is on no
trust scale (``Forecast(scaled=False)``): a comparison scores only its correlation with the
reports, as the thesis did. Nothing is learned. A user who never critiqued gets a constant 0,
which is still a valid (uninformative) forecast.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ._intervals import check_splits, report_intervals
from .base import Forecast, UserSplit


class AUTC:
    """Cumulative sum of critiques at each test report (see the module docstring)."""

    name = "AUTC"

    def fit(self, splits: Sequence[UserSplit]) -> AUTC:
        """Nothing to learn; checks the splits."""
        check_splits(splits)
        return self

    def predict(self, split: UserSplit) -> Forecast:
        """The running sum of critiques at each test report's frame."""
        iv = report_intervals(split)
        if "critique" in iv.frames.columns:
            c = np.nan_to_num(iv.frames["critique"].to_numpy(dtype=float), nan=0.0)
        else:
            c = np.zeros(len(iv.frames))
        rows = iv.test["row"].to_numpy(dtype=int)
        return Forecast(point=np.cumsum(c)[rows], scaled=False)


__all__ = ["AUTC"]
