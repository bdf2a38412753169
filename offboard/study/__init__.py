"""Monte-Carlo studies (issue 14): a study file or a comparison becomes a plan of runs
(:mod:`.plan`), flown on an executor (:mod:`.executors`: local processes or Dask) by
:func:`.runner.run_study`, each run's record stored as it finishes (:mod:`.store`), tables
from the records (:mod:`.report`).

The names below load on first use: ``fqlsni`` builds every sub-command's parser at start,
and importing the executors (the comparison, the tuning, scipy) there cost every command,
``fqlsni fly`` included, a second."""

from importlib import import_module

_EXPORTS = {"DaskExecutor": "executors", "LocalExecutor": "executors", "make_executor": "executors",
            "RunSpec": "plan", "plan_study": "plan", "StudyOutcome": "runner", "run_study": "runner",
            "StudySpec": "spec", "load_study": "spec", "parse_study": "spec"}

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(f"offboard.study.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'offboard.study' has no attribute {name!r}")
