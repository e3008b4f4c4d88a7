"""What happened, durably: the campaign store, one SQLite file.

:class:`Store` (:mod:`.database`) owns the file; its tables are in :mod:`.schema`.
"""

from odocal.coordinator.store.database import MAX_TELEMETRY_BYTES, Store, StoreError
from odocal.coordinator.store.schema import SCHEMA_VERSION, ParamsRow, RunRow

__all__ = ["MAX_TELEMETRY_BYTES", "SCHEMA_VERSION", "ParamsRow", "RunRow", "Store", "StoreError"]
