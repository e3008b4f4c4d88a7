"""The campaign in Rerun: entity paths and their archetypes, the blueprint (views), the
recorder and its sinks (file, viewer, gRPC), the per-run adapter fed by the bus, the results
view and headless screenshots.

Depends on the results and estimation packages for what it shows; nothing else of the
coordinator depends on it except the application layer that wires it in.
"""
