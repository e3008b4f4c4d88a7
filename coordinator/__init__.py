"""odocal's coordinator: fleet calibration campaigns.

Subpackages, each answering one question, imports pointing one way
(application → campaign, recording → results → estimation → :mod:`odocal.schemas`):

``estimation``  what the runs say about a robot's dimensions (pure numerics)
``results``     what a campaign hands to people (``results.json``, report, exports)
``campaign``    what to drive, on which track, when to retry, how parameters are applied
``recording``   what Rerun shows
``store``       the SQLite store (one owner of the file)
``fleet_bus``   the robots on the bus, as the coordinator sees them
``app``, ``cli`` the ``odocal-coordinator`` commands: parse options and wire the parts
"""
