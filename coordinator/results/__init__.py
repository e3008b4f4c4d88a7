"""What a campaign hands to people: ``results.json`` (assembled here and nowhere else), the
report with its figures, and parameter exports in the formats labs keep.

Reads the store and the estimation package; knows nothing of the bus, the campaign's threads
or Rerun.
"""
