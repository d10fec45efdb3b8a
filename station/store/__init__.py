"""What the station keeps: results database, durable event outbox, artifacts, zarr raw archive."""

from station.store.database import RESULT_STATES, Store

__all__ = ["RESULT_STATES", "Store"]
