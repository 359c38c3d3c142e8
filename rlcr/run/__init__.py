"""Algorithm 1 end to end and what a run leaves behind: `pipeline` (strategy -> references -> closed loop ->
audit, and `RunConfig`), `files` (the run folder's files, read and written, and the folder rule), `figures`
(the paper's figures 5-9 from a run folder).

    outcome = run(RunConfig(scenario="paper-2v", strategy="search", plant="kinematic", video=False))
    write_run(outcome, "runs/paper-2v")
"""

from rlcr.run.pipeline import (
    RunConfig,
    RunError,
    RunOutcome,
    compute_strategy,
    metrics,
    run,
    summary_table,
    write_run,
    write_run_files,
)

__all__ = ["RunConfig", "RunError", "RunOutcome", "compute_strategy", "metrics", "run", "summary_table",
           "write_run", "write_run_files"]
