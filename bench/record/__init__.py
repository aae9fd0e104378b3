"""The run record: its format (:mod:`.format`), the index of runs (:mod:`.index`), the
writer that records a run as it happens (:mod:`.writer`) and the one reader every command
uses (:mod:`.reader`)."""

from .filters import FilterError, RunFilter
from .format import runs_dir
from .index import SqliteIndex, open_index
from .protocols import ResultsDatabase, RunIndex, RunSink
from .reader import Acquisition, CheckRecord, RecordError, RunRecord, StepRecord, find_run
from .writer import RunStore

__all__ = [
    "Acquisition",
    "CheckRecord",
    "FilterError",
    "RecordError",
    "ResultsDatabase",
    "RunFilter",
    "RunIndex",
    "RunRecord",
    "RunSink",
    "RunStore",
    "SqliteIndex",
    "StepRecord",
    "find_run",
    "open_index",
    "runs_dir",
]
