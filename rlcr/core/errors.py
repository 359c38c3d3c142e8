"""The root of rlcr's own errors, so the command line can report any of them in one line without a traceback.

`exit_code` 2 means the input was wrong (a file, a value, a name); 1 means the input was fine but the method
could not deliver (no strategy, an infeasible reference, engines that disagree).
"""


class RlcrError(Exception):
    """An error of rlcr worded for its user."""

    exit_code = 2


class RlcrFailure(RlcrError):
    """The input was valid, but a stage of the pipeline could not deliver."""

    exit_code = 1
