"""odocal: distributed odometry calibration for fleets of Pololu 3pi+ robots.

The distribution installs the project's top-level folders under this namespace:
``schemas/`` as :mod:`odocal.schemas`, ``agent/`` as :mod:`odocal.agent`,
``coordinator/`` as :mod:`odocal.coordinator` and ``simswarm/`` as :mod:`odocal.simswarm`.

Run from the repository's root, ``import odocal`` finds this folder before any installed
copy; the subpackages then live beside it (``../coordinator`` for ``odocal.coordinator``), so
the root joins the package's search path — only in a source tree (``pyproject.toml`` next to
this folder), never in an installed one.
"""

from pathlib import Path

__version__ = "0.1.0"

_root = Path(__file__).resolve().parent.parent
if (_root / "pyproject.toml").is_file() and (_root / "coordinator").is_dir():
    __path__.append(str(_root))
