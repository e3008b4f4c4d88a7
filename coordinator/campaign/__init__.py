"""Running a campaign: what each robot drives (the plan), the shared physical tracks, the person
in the loop, and the runner that walks every robot through baseline, calibration, estimation,
apply and post-calibration with an explicit retry policy.

Talks to robots through :mod:`odocal.coordinator.fleet_bus` and writes everything to
:mod:`odocal.coordinator.store` before acting on it; turns runs into estimates through the
estimation package and into ``results.json`` through the results package.
"""
