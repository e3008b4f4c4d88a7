"""``odocal-coordinator``'s subcommands: each module a subcommand's parser and its handler.

:mod:`odocal.coordinator.cli` assembles them (and keeps ``run-fleet``'s own options);
``common`` holds the options several commands share.
"""
