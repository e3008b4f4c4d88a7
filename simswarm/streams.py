r"""The simulator's random streams: one per robot, per run and per use, drawn in blocks.

Reproducibility rests on one rule: a draw that shapes a robot's run comes from a stream that
belongs to that robot and that run, so what one robot draws never depends on what the others
do, on the order their runs start or on how long a robot sat idle. Robot :math:`i`'s run with
ordinal :math:`r` (its count of accepted ``Run`` commands since the fleet was created, kept
across power cycles) draws its use :math:`u` from

.. math::

    \texttt{SeedSequence}(\text{seed},\ \text{spawn\_key} = (u, i, r)),

with the uses :data:`SLIP`, :data:`GLITCH`, :data:`SENSOR_NOISE` and :data:`OPERATOR`. What is
drawn once at scenario load keeps its fleet-wide stream (``spawn_key = (u,)``): the truths
(0, :mod:`odocal.schemas.scenario`), the encoders' initial phases (:data:`PHYSICS_AT_LOAD`), the
track prints' scales and the lighting before any run (:data:`OPERATOR_AT_LOAD`); the transport's
fault streams are per robot (``(4, i)``, :mod:`odocal.simswarm.sim_url`).

Draws made every control period (slip, glitches, sensor noise) come in blocks: a
:class:`DrawBlocks` holds, per robot, ``block`` rows of ``width`` draws from the robot's current
run stream and a cursor; the compiled loops take the next row of each robot that needs one,
and the caller refills a robot's block from its stream when fewer rows are left than one call
may take (the rows left over are dropped, the same way whatever the other robots do).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

#: Fleet-wide streams, drawn once when the fleet is built.
PHYSICS_AT_LOAD, OPERATOR_AT_LOAD = 1, 3
#: Per robot and run: the slip process, encoder glitches, line-sensor noise, the operator's
#: hands (placement, lighting, the ruler and angle gauge).
SLIP, GLITCH, SENSOR_NOISE, OPERATOR = 5, 6, 7, 8


def run_stream(seed: int, use: int, robot: int, ordinal: int) -> np.random.Generator:
    """Robot ``robot``'s stream for ``use`` in its run number ``ordinal`` (module docstring)."""
    if min(robot, ordinal) < 0:
        raise ValueError(f"robot index and run ordinal must be >= 0, got {robot}, {ordinal}")
    seq = np.random.SeedSequence(seed, spawn_key=(use, robot, ordinal))
    return np.random.default_rng(seq)


class DrawBlocks:
    """Per robot, a block of draws from its current stream, consumed row by row.

    Parameters
    ----------
    n
        Number of robots.
    block
        Rows per robot and block.
    width
        Draws per row.
    kind
        ``"normal"`` (standard normal) or ``"uniform"`` (on [0, 1)).

    Attributes
    ----------
    values
        ``(n, block, width)`` the draws; compiled code reads ``values[i, cursor[i]]``.
    cursor
        ``(n,)`` int64, each robot's next unused row.
    """

    def __init__(self, n: int, block: int, width: int = 1, kind: str = "normal") -> None:
        if kind not in ("normal", "uniform"):
            raise ValueError(f"kind must be 'normal' or 'uniform', got {kind!r}")
        if block < 1 or width < 1:
            raise ValueError(f"block and width must be >= 1, got {block}, {width}")
        self.block, self.width, self.kind = block, width, kind
        self.values = np.zeros((n, block, width))
        self.cursor = np.zeros(n, dtype=np.int64)  # all zeros until start() gives a stream
        self._rngs: list[np.random.Generator | None] = [None] * n

    def start(self, i: int, rng: np.random.Generator) -> None:
        """Robot ``i`` draws from ``rng`` from now on; its block is refilled from it at once."""
        self._rngs[i] = rng
        self.refill(i)

    def refill(self, i: int) -> None:
        """A fresh block for robot ``i`` from its stream (the rest of the old one is dropped)."""
        rng = self._rngs[i]
        if rng is None:
            raise RuntimeError(f"robot {i} has no random stream yet (start() it first)")
        shape = (self.block, self.width)
        self.values[i] = rng.standard_normal(shape) if self.kind == "normal" else rng.random(shape)
        self.cursor[i] = 0

    def refill_low(self, reserve: int) -> None:
        """Refill every robot with fewer than ``reserve`` rows left."""
        for i in np.flatnonzero(self.cursor > self.block - reserve).tolist():
            self.refill(i)

    def take(self, i: int, rows: int) -> NDArray[np.float64]:
        """The next ``rows`` rows of robot ``i`` (``rows <= block``), refilling as needed."""
        if self.cursor[i] + rows > self.block:
            self.refill(i)
        c = int(self.cursor[i])
        self.cursor[i] = c + rows
        return self.values[i, c : c + rows].copy()
