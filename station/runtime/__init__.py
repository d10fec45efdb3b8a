"""The running station as a few services wired by one small :class:`Station`.

``from station.runtime import Station`` (the daemon), ``run_inspection`` /
``teach_recipe`` / ``process_and_decide`` (the path ``station inspect``, the evaluation
and the benches share with the daemon). The services and who owns what:
``docs/design.md``, "Station services".
"""

from station.runtime.inspection import process_and_decide, run_inspection, teach_recipe
from station.runtime.jobs import Job
from station.runtime.station import Station

__all__ = ["Job", "Station", "process_and_decide", "run_inspection", "teach_recipe"]
